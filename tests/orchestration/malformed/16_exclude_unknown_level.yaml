# expect: key 'exclude[0].model.head.name': not a level of this axis
# expect: allowed: mlp, cascade
grid: {model.head.name: [mlp, cascade]}
exclude: [{model.head.name: mpl}]

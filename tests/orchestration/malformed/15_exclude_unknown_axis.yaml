# expect: key 'exclude[0]': not an axis of this sweep
# expect: did you mean 'model.head.name'
grid: {model.head.name: [mlp, cascade]}
exclude: [{model.head.nam: mlp}]

# expect: key 'model.fusion.name': unknown fusion
# expect: allowed: bev, flatten, gaussian
grid: {model.fusion.name: [gaussian, gausian]}

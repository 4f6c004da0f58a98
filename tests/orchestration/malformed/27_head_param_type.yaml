# expect: key 'model.head.params
grid: {model.head.name: [mlp]}
base: {model: {head: {params: {no_such_knob: 3}}}}

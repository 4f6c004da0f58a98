# expect: key 'grid.seed'
grid: {seed: [0, 1]}

# expect: invalid YAML at line 4
grid:
  train.lr: [0.1, 0.2
seeds: [0]

# expect: key 'grid.train.lr'
# expect: valid list
grid: {train.lr: 0.1}

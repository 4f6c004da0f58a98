# expect: key 'grid.train.lr': needs at least one value
grid: {train.lr: []}

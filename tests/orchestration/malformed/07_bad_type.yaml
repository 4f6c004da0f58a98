# expect: key 'train.epochs'
# expect: valid integer
grid: {train.epochs: [1, many]}

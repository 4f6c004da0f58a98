# expect: key 'train.lr'
# expect: greater than 0
grid: {train.lr: [-0.1]}

# expect: key 'train.lr.value': 'train.lr' is not a mapping
grid: {train.lr.value: [0.1]}

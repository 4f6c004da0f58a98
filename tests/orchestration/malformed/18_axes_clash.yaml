# expect: key 'train.lr': set by both axis 'train.lr' and axis 'variant'
grid: {train.lr: [0.1, 0.2]}
variants: {fast: {train.lr: 0.5}}

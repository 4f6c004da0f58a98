# expect: key 'gird': unknown key
# expect: did you mean 'grid'
gird: {train.lr: [0.1]}

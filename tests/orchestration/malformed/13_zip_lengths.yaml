# expect: key 'zip.sched': zip keys must list the same number of values
zip: {sched: {train.lr: [0.1, 0.2], train.epochs: [1]}}

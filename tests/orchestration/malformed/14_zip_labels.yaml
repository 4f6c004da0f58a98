# expect: key 'zip.sched.labels'
zip: {sched: {train.lr: [0.1, 0.2], labels: [only_one]}}

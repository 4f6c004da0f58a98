# expect: key 'seeds'
seeds: 3

# expect: key 'seeds': seeds repeat
seeds: [0, 1, 0]

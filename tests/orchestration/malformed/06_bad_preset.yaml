# expect: key 'data.preset'
# expect: allowed: tiny, paper
base: {data: {preset: huge}}

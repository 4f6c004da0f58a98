# expect: key 'metrics[0].goal'
# expect: allowed: max, min
metrics: [{name: epdms, goal: maximise}]

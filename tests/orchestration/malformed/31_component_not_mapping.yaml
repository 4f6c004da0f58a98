# expect: key 'model.fusion'
# expect: valid dictionary
base: {model: {fusion: gaussian}}

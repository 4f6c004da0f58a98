# expect: key 'model.fusoin': unknown key
# expect: did you mean 'fusion'
grid: {model.fusoin.name: [gaussian]}

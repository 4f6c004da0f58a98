# expect: key 'model.fusion.params.num_gausians': unknown key
# expect: did you mean 'num_gaussians'
variants:
  few: {model.fusion.params.num_gaussians: 64}
  typo: {model.fusion.params.num_gausians: 64}

# No class paths from YAML: only registry names.
# expect: key 'model.fusion.name': unknown fusion
base: {model: {fusion: {name: "gfexp.models.fusion.gaussian:GaussianFusion"}}}

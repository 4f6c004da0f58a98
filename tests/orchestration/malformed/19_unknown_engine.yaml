# expect: key 'engine.name': unknown engine
# expect: allowed: local, ray
engine: {name: slurm}

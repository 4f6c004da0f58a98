# The implicit branch reading the explicit Gaussians instead of the LiDAR (implicit_keys: explicit,
# the released code's choice), over 3 seeds and both heads: sweeps/gaussian_mlp_small.yaml's
# screen found it lifting gaussian + mlp from 75.0 to 83.3 EPDMS at seed 0 (its training trajectory
# loss 4.35 against 7.0). The question here is whether it holds over seeds and what it costs the
# cascade row and the map (1.5 x the prior = 60.6 % mIoU).
#   gfexp run sweeps/gaussian_implicit_keys_small.yaml
name: gaussian_implicit_keys_small
extends: [scales/small.yaml]
variants:
  implicit_explicit: {model.fusion.params.implicit_keys: explicit}
  # and the implicit features started from the ego status (implicit_status)
  implicit_explicit_status: {model.fusion.params.implicit_keys: explicit, model.fusion.params.implicit_status: true}
zip:
  head:
    labels: [mlp, cascade]
    model.head: [{name: mlp}, {name: cascade}]
exclude:
  - {variant: implicit_explicit, head: cascade}
seeds: [0, 1, 2]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "gaussian with implicit_keys explicit at the small scale (3 seeds)"
engine: {name: local, jobs: 2}

# How much of the shared trunk's gradient may the cascade's planning loss take? (docs/design.md,
# "Making planners learn": the cascade's planning loss drowned the map.) trajectory_weight scales
# the score and L1 terms together, so the head's own balance stays; the small base's value is 0.6
# (DD's 12 / 20). The rows at 12 are learning_small's cascade runs at commit 91d17f8. Seed 0:
# flatten mIoU 58.3 % at 0.6, 56.2 % at 2.4 (54.0 % at 12), EPDMS 80.1 / 80.4 (78.6); gaussian
# 58.3 % at 0.6 (49.5 % at 12), EPDMS 82.7 (82.5); gaussian at 2.4 not run to the end.
# CPU: about 10 (flatten) and 15 (gaussian) minutes per run, two at once.
#   gfexp run sweeps/cascade_traj_weight_small.yaml
name: cascade_traj_weight_small
# the small scale's component sizes (sweeps/scales/small.yaml), as learning_small's runs
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  gaussian: {}
grid:
  model.head.params.trajectory_weight: [0.6, 2.4]
seeds: [0]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [model.head.params.trajectory_weight]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "The cascade's planning-loss weight at the small scale (one seed)"
engine: {name: local, jobs: 2}

# Does more map weight lift the mlp head's maps? (docs/design.md, "What issue 8's criteria still
# need", item 1.) The mlp head's trajectory L1 at half TransFuser's weight (5 instead of 10); the
# weight-10 rows are learning_small's flatten / gaussian + mlp. Seed 0: flatten mIoU 60.9 % (59.8 %
# at 10), gaussian 59.8 % (60.2 %); EPDMS 76.6 / 77.4 (79.6 / 75.8), within the history-comfort
# spread of one seed. So no: the mlp rows keep 10.
# CPU: about 10 (flatten) and 15 (gaussian) minutes per run, two at once.
#   gfexp run sweeps/mlp_traj_weight_small.yaml
name: mlp_traj_weight_small
# the small scale's component sizes (sweeps/scales/small.yaml), as learning_small's runs
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  gaussian: {}
zip:
  trajectory_weight:
    labels: ["5"]
    model.head:
      - {name: mlp, params: {trajectory_weight: 5.0, status_rollout: false}}  # as it ran, before the rollout
seeds: [0]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [trajectory_weight]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "The mlp head's trajectory-loss weight at the small scale (one seed)"
engine: {name: local, jobs: 2}

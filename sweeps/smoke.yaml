# The README's main job: the three fusion backends x {mlp, cascade} planning heads at the tiny
# preset, one seed, trained and evaluated end to end on a generated tiny dataset (CPU), then the
# table rendered from the store. Aim: under 10 minutes on 2 CPU cores.
#
#   gfexp run sweeps/smoke.yaml --dry-run     # the 6 runs, their ids and overrides
#   gfexp run sweeps/smoke.yaml               # train + evaluate; skips runs already done
#   gfexp table sweeps/smoke.yaml --format latex
name: smoke
base:
  name: smoke
  data: {preset: tiny, train_scenes: 12, val_scenes: 2, test_scenes: 6}
  train: {epochs: 1, batch_size: 8, warmup_epochs: 0, max_steps_per_epoch: 6}
grid:
  model.fusion.name: [flatten, bev, gaussian]
  model.head.name: [mlp, cascade]
seeds: [0]
metrics:
  - {name: epdms, goal: max}
  - {name: pdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [model.fusion.name]
  columns: [model.head.name]
  metrics: [epdms, pdms]
  extras: [params_m]
  caption: "Smoke sweep (tiny preset, 1 seed): EPDMS and PDMS per fusion backend and planning head"
engine: {name: local, jobs: 1}

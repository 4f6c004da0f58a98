# gaussian + mlp with the implicit branch reading the explicit Gaussians instead of the LiDAR
# (implicit_keys: explicit, the released code's choice) over 3 seeds: the screen of
# sweeps/gaussian_mlp_small.yaml found it at seed 0 lifting the row from 75.0 to 83.3 EPDMS (its
# training trajectory loss ending at 4.35 against 7.0). Over seeds it does not hold:
#   seed 0 / 1 / 2: 83.3 / 72.8 / 76.4 = 77.5 +- 5.4 (learning_small: 75.0 / 75.8 / 74.7 = 75.1 +- 0.6),
#   the loss ending at 4.4 / 9.0 / 6.2; mIoU 61.3 / 64.0 / 62.4 %.
# When the planning features pick up the scene is chance at 228 steps: the mean rises, the spread
# triples. Runs at 4c2d208, 14-18 min each, two at once on the 2-core AMD EPYC.
#   gfexp run sweeps/gaussian_implicit_keys_small.yaml
name: gaussian_implicit_keys_small
extends: [scales/small.yaml]
variants:
  implicit_explicit: {model.fusion.params.implicit_keys: explicit}
zip:
  head:
    labels: [mlp]
    model.head: [{name: mlp}]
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
  caption: "gaussian + mlp with implicit_keys explicit at the small scale (3 seeds)"
engine: {name: local, jobs: 2}

# Does planning as offsets from the constant-velocity rollout of the ego's velocity steady the mlp
# rows? (docs/design.md, "What issue 8's criteria still need", item 2: their seed spread is history
# comfort, whether the first 0.5 s continues the ego's motion.) `model.head.params.status_rollout`
# on; the rows without it are results/learning.md's mlp rows at de376b9, seed for seed. Seeds 0-2,
# EPDMS (HC) with it, without it in brackets:
#   flatten + mlp   79.6 / 80.1 / 79.8 = 79.8 +- 0.2, HC 61.4 +- 0.5 %   (77.7 +- 4.5, HC 53.6 +- 13.2 %)
#   bev + mlp       83.8 / 77.7 / 82.4 = 81.3 +- 3.2, HC 63.9 +- 8.3 %   (79.0 +- 2.9, HC 41.1 +- 20.9 %)
#   gaussian + mlp  75.0 / 75.8 / 74.7 = 75.1 +- 0.6, HC 64.4 +- 4.8 %   (75.3 +- 1.2, HC 49.4 +- 19.0 %)
# So the small scale's mlp plans from the rollout since 0df751c (these are learning_small's runs).
# Runs at 0f3066d, 9.5-16.3 min each, two at once.
#   gfexp run sweeps/mlp_status_rollout_small.yaml
name: mlp_status_rollout_small
# the small scale's component sizes (sweeps/scales/small.yaml), as learning_small's runs
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  gaussian: {}
  bev: {model.fusion: {name: bev}}
zip:
  head:
    labels: [mlp_rollout]
    model.head:
      - {name: mlp, params: {status_rollout: true}}
seeds: [0, 1, 2]
metrics:
  - {name: epdms, goal: max}
  - {name: hc, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head]
  metrics: [epdms, hc, miou]
  scale: {epdms: 100, hc: 100, miou: 100}
  digits: 1
  caption: "The mlp head planning offsets from the constant-velocity rollout (small scale, 3 seeds)"
engine: {name: local, jobs: 2}

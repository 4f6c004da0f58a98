# Does planning as offsets from the constant-velocity rollout of the ego's velocity steady the mlp
# rows? (docs/design.md, "What issue 8's criteria still need", item 2: their seed spread is history
# comfort, whether the first 0.5 s continues the ego's motion.) `model.head.params.status_rollout`
# on; the rows without it are learning_small's mlp rows, seed for seed. CPU about 13 (flatten),
# 15 (gaussian) and 16 (bev) minutes per run, two at once.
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

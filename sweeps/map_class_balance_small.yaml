# Does another map class balance lift the maps of flatten and gaussian to 1.5 x the prior?
# (docs/design.md, "What issue 8's criteria still need", item 1: their weak classes are walkway,
# static objects and vehicles.) The map CE weighs each class by its batch frequency^-class_balance;
# the small base uses 0.5, learning_small's flatten / gaussian + mlp rows are its reference.
# One seed; CPU about 25 min per level (both runs, two at once). Seed 0: no, 0.5 is the best of
# the three. At 0.75 (commit 220646f) flatten 55.0 % (59.8 % at 0.5), gaussian 55.7 % (60.2 %):
# static objects 21 / 19 % (34 / 30 %), pedestrians 12 / 11 % (20 / 16 %), the rare classes
# over-predicted; EPDMS 79.5 / 78.1. At 0.25 (commit 969ff4d) flatten 58.4 %, gaussian 57.0 %
# (pedestrians 0); EPDMS 78.9 / 77.1.
#   gfexp run sweeps/map_class_balance_small.yaml
name: map_class_balance_small
# the small scale's component sizes (sweeps/scales/small.yaml), as learning_small's runs
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  gaussian: {}
zip:
  head:
    labels: [mlp]
    model.head:
      - {name: mlp, params: {status_rollout: false}}  # as it ran, before the small scale's rollout
grid:
  model.map_params.class_balance: [0.25, 0.75]
seeds: [0]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [model.map_params.class_balance]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "Map class balance at the small scale (one seed)"
engine: {name: local, jobs: 2}

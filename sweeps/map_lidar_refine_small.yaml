# Does a wider LiDAR refinement lift the maps of flatten and gaussian to 1.5 x the prior?
# (docs/design.md, "What issue 8's criteria still need", item 1: their weak classes are walkway,
# static objects and vehicles, and static objects and vehicles come mostly from the LiDAR cells the
# refinement reads.) The small base refined at width 32 then (64 since ad64eec, the cascade at tw
# 0.3); learning_small's flatten / gaussian rows at 32 were its reference (seed 0, mIoU: mlp 59.8 /
# 60.2 %, cascade 58.3 / 58.3 %).
# One seed; CPU about 15 min per head (two runs at once). Seed 0 at 64, mIoU flatten / gaussian
# (EPDMS in brackets):
#   mlp                      62.1 / 63.6 %  (77.6 / 76.4)  walkway 84 / 88 %, static objects 35 / 39 %
#   cascade, tw 0.6          60.6 / 59.3 %  (79.1 / 80.5)
#   cascade, tw 0.3          60.9 / 61.5 %  (80.3 / 80.5)  top-1 agreement 40 % (gaussian)
#   cascade, tw 0.15         60.3 / 61.7 %  (80.3 / 79.4)
# So at 64 every row clears 1.5 x the prior (60.6 %) at seed 0, the cascade's only at tw 0.3 or
# below, and by under a point; halving the planning pull again gains nothing. Runs at d201e74 with
# 0a2eee4's deformable-attention edits then uncommitted (mlp, cascade at 0.6), 4e47e32 (tw 0.3)
# and 7b0988f (tw 0.15); those edits change only the order of sums.
# Wall per run 9.6-17.4 min (the refinement's wider convs add ~3 min to a gaussian run).
# Seeds 1 and 2 of the mlp and tw 0.3 rows: sweeps/map_refine_seeds_small.yaml.
#   gfexp run sweeps/map_lidar_refine_small.yaml
name: map_lidar_refine_small
# the small scale's component sizes (sweeps/scales/small.yaml), as learning_small's runs
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  gaussian: {}
zip:
  head:
    labels: [mlp, cascade_tw0.6, cascade_tw0.3, cascade_tw0.15]
    model.head:
      - {name: mlp, params: {status_rollout: false}}  # as it ran, before the small scale's rollout
      # the small scale's planning pull on the trunk when this ran (DD's 12 / 20), then half of it
      # (the small scale's since) and a quarter
      - {name: cascade, params: {trajectory_weight: 0.6}}
      - {name: cascade, params: {trajectory_weight: 0.3}}
      - {name: cascade, params: {trajectory_weight: 0.15}}
grid:
  model.map_params.lidar_refine: [64]
seeds: [0]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "LiDAR refinement width at the small scale (one seed)"
engine: {name: local, jobs: 2}

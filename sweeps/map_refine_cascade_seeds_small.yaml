# Do the cascade maps of flatten and gaussian stay above 1.5 x the prior over seeds with the
# LiDAR refinement at width 64 and the cascade's planning pull halved (trajectory_weight 0.3)?
# (sweeps/map_lidar_refine_small.yaml found both at seed 0: 60.9 / 61.5 % against 60.6 %.) Seeds
# 1 and 2 of those two rows; CPU about 32 min (four runs, two at once).
#   gfexp run sweeps/map_refine_cascade_seeds_small.yaml
name: map_refine_cascade_seeds_small
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  gaussian: {}
zip:
  head:
    labels: [cascade_tw0.3]
    model.head:
      - {name: cascade, params: {trajectory_weight: 0.3}}
grid:
  model.map_params.lidar_refine: [64]
seeds: [1, 2]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "Cascade maps at refine 64 and trajectory_weight 0.3, seeds 1 and 2"
engine: {name: local, jobs: 2}

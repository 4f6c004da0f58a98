# Do the maps of flatten and gaussian stay above 1.5 x the prior over seeds with the LiDAR
# refinement at width 64 and the cascade's planning pull halved (trajectory_weight 0.3)?
# (sweeps/map_lidar_refine_small.yaml found every row there at seed 0: mlp 62.1 / 63.6 %, cascade
# 60.9 / 61.5 % against 60.6 %.) Seeds 1 and 2 of those four rows; CPU about 30 min per head
# (four runs, two at once).
#   gfexp run sweeps/map_refine_seeds_small.yaml
name: map_refine_seeds_small
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  gaussian: {}
zip:
  head:
    labels: [cascade_tw0.3, mlp]
    model.head:
      - {name: cascade, params: {trajectory_weight: 0.3}}
      - {name: mlp}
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
  caption: "Maps at refine 64 (the cascade at trajectory_weight 0.3), seeds 1 and 2"
engine: {name: local, jobs: 2}

# Do the maps of flatten and gaussian stay above 1.5 x the prior over seeds with the LiDAR
# refinement at width 64 and the cascade's planning pull halved (trajectory_weight 0.3)?
# (sweeps/map_lidar_refine_small.yaml found every row there at seed 0: mlp 62.1 / 63.6 %, cascade
# 60.9 / 61.5 % against 60.6 %.) Seeds 1 and 2 of those four rows; CPU about 30 min per head
# (four runs, two at once).
# Seeds 0 / 1 / 2, mIoU (EPDMS): flatten + cascade 60.9 / 61.4 / 60.5 % (80.3 / 78.9 / 75.8),
# gaussian + cascade 61.5 / 62.9 / 60.7 % (80.5 / 81.7 / 78.1), flatten + mlp 62.1 / 60.9 / 60.3 %
# (77.6 / 82.1 / 73.2), gaussian + mlp 63.6 / 62.8 / 62.7 % (76.4 / 74.0 / 75.3): every map above
# 60.6 % on average. Seeds 1-2 at 6c606c4 (cascade) and 60abe13 (mlp); 9.0-15.9 min a run.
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
      - {name: mlp, params: {status_rollout: false}}  # as it ran, before the small scale's rollout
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

# Does the cascade's score loss starve the map? (docs/design.md, "Making planners learn", item 1
# of what is left.) The softmax cross-entropy over 20 anchors starts at ln 20 = 3.0 per stage where
# DiffusionDrive's focal loss (mean over B x K, bias logit(0.01)) starts at ~0.056: at DD's
# cls_weight 10 the classification term is ~53 x DD's. cls_weight 0.2 gives it DD's starting
# scale. The reference rows (cls_weight 10) are learning_small's flatten / gaussian + cascade.
# One seed; CPU about 30 min for both runs, two at once. Seed 0 at 91d17f8 (docs/design.md): maps up
# (flatten 57.6 %, gaussian 61.2 % against 54.0 / 49.5 %), scores collapsed (top-1 agreement 17 / 4 %),
# EPDMS down (73.4 / 73.1 against 78.6 / 82.5).
#   gfexp run sweeps/cascade_cls_weight_small.yaml
name: cascade_cls_weight_small
base: base/small.yaml
variants:
  flatten:
    model.fusion:
      name: flatten
      params: {dim: 64, n_layer: 2, bev_downsample: 2, embd_pdrop: 0.0, attn_pdrop: 0.0, resid_pdrop: 0.0}
  gaussian: {}
# the whole head block, so that the base's trajectory_weight 0.6 (set since) stays out: these are
# the runs at DD's 12 that the numbers above come from
zip:
  cls_weight:
    labels: ["0.2"]
    model.head:
      - {name: cascade, params: {stages: 2, num_anchors: 20, dim: 64, ffn_dim: 256, num_heads: 4, cls_weight: 0.2}}
seeds: [0]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [cls_weight]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "Cascade score-loss weight at the small scale (one seed)"
engine: {name: local, jobs: 2}

# Why does gaussian + mlp underfit at the small scale (docs/design.md, "What issue 8's criteria
# still need")? A fresh mlp head trained for the same 229 steps on its *frozen* final features
# plans 0.49 m off the expert (test L1), where the jointly trained head is 0.78 m off; on flatten's
# and bev's the two agree (0.45 / 0.48, 0.38 / 0.41). So the features it plans from become
# informative late. The planning cue is in the implicit branch (f_imp alone: 0.47; f_exp alone
# 0.82), which only the trajectory loss trains. The rows test two ways to speed that up:
#   implicit_explicit  the implicit branch attends to the map-supervised explicit Gaussians instead
#                      of the LiDAR (the released code's choice, implicit_keys: explicit)
#   batch8             twice the optimiser steps in the same samples (train.batch_size 8)
#   implicit_status    the implicit features start from the ego status (f_imp + Linear(status)), so
#                      what they gather can depend on it from the first block
#   implicit_init_std1 the implicit features start at N(0, 1) (nn.Embedding's init, the released
#                      code's) instead of N(0, 0.02), so its global attention does not start as 128
#                      copies of one query
#   gfexp run sweeps/gaussian_mlp_small.yaml
name: gaussian_mlp_small
extends: [scales/small.yaml]
variants:
  implicit_explicit: {model.fusion.params.implicit_keys: explicit}
  implicit_status: {model.fusion.params.implicit_status: true}
  implicit_init_std1: {model.fusion.params.implicit_init_std: 1.0}
zip:
  head:
    labels: [mlp]
    model.head: [{name: mlp}]
seeds: [1]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "gaussian + mlp at the small scale: what speeds up its planning features"
engine: {name: local, jobs: 2}

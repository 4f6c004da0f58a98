# Why does gaussian + mlp underfit at the small scale, and what speeds up its planning features?
# (docs/design.md, "What issue 8's criteria still need", item 2.)
#
# Diagnosis (results/frozen_probe.py, results/learning/frozen_probe.json): a fresh mlp head trained
# for the run's 228 steps on its *frozen* final features plans 0.48 m off the expert (test L1),
# where the jointly trained head is 0.78 m off; on flatten's and bev's features the two agree
# (0.41 / 0.48, 0.38 / 0.41). So its features carried the plan only late, and the head could not
# follow. The plan is in the implicit branch (a fresh head on f_imp alone: 0.47; on f_exp alone:
# 0.82), which only the trajectory loss trains, through global attention whose 128 queries end as
# copies of one (f_imp's std over tokens 0.005, over scenes 0.41).
#
# The screen, one seed each beside learning_small's gaussian + mlp (75.0 / 75.8 / 74.7 at seeds
# 0 / 1 / 2, training trajectory loss ending at 7.0 / 7.0 / 6.7), EPDMS and that loss's last epoch:
#   implicit_explicit         the implicit branch attends to the map-supervised explicit Gaussians,
#                             not the LiDAR (implicit_keys: explicit, the released code's): seed 1
#                             72.8 (9.0); seeds 0 and 2 in gaussian_implicit_keys_small.yaml
#   implicit_status           the implicit features start as f_imp + Linear(status): 77.0 (6.5)
#   implicit_init_std1        f_imp drawn from N(0, 1) (nn.Embedding's init, the released code's)
#                             instead of N(0, 0.02): 76.1 (7.0)
#   implicit_explicit_status  both of the first two: 75.7 (7.4); at seed 0 72.3 (8.7)
#   and at seed 0 twice the optimiser steps (a variant {train.batch_size: 8}): 75.0 (6.8). Those two
#   seed-0 runs are this file with `seeds: [0]` (and that variant): 4e843dc3cce8f6b4, 9e5119c6077c7450.
# None lifts the row by the 5 points over the ego-MLP it needs (77.3) over seeds: the small base
# keeps the paper's implicit branch. Runs at 4c2d208 / a8085fb (the two implicit options as
# committed in 58d733a), 14-18 min each, two at once on the 2-core AMD EPYC.
#   gfexp run sweeps/gaussian_mlp_small.yaml
name: gaussian_mlp_small
extends: [scales/small.yaml]
variants:
  implicit_explicit: {model.fusion.params.implicit_keys: explicit}
  implicit_status: {model.fusion.params.implicit_status: true}
  implicit_init_std1: {model.fusion.params.implicit_init_std: 1.0}
  implicit_explicit_status: {model.fusion.params.implicit_keys: explicit, model.fusion.params.implicit_status: true}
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
  caption: "gaussian + mlp at the small scale: what speeds up its planning features (seed 1)"
engine: {name: local, jobs: 2}

# Issue 8's evidence: do trained planners learn from their sensors at a budget 2 CPU cores allow?
# Each fusion backend x {mlp, cascade} at the `small` scale, 3 seeds, beside the baseline planners
# on the same filtered test split. results/learning.md is rendered from this sweep's store.
# The opt-in fixes of issue 8 are on (docs/design.md, "Making planners learn at CPU budgets"):
# here the mlp head's direct status path, 10 m output units and plan as offsets from the
# constant-velocity rollout, and the cascade's planning loss at DD's 12 / 40; in the small base
# every map head's learned per-cell prior and LiDAR refinement, cones and barriers on every
# shoulder, and 2 head-only epochs after the joint 6 (train.head_epochs, since 302742f). Without
# the first two and the map's (this file at commit 35097c4) the mlp rows drove every scene at the
# training set's mean speed and every map scored below the no-input prior; without the rollout (at
# 5cf18b2) their seeds' history comfort decided their spread; without the head epochs (at 3198dc7)
# gaussian + mlp stayed 2.8 over the ego-MLP floor.
#
#   gfexp run sweeps/learning_small.yaml            # resumable: finished runs are skipped
#   gfexp table sweeps/learning_small.yaml
#   gfexp diagnose results/runs/<id>                # anchor choice, map vs prior, per-kind baselines
name: learning_small
# the small base and every component's small params (scales/small.yaml, where the mlp's and the
# cascade's issue-8 settings are written once)
extends: [scales/small.yaml]
variants:
  flatten: {model.fusion: {name: flatten}}
  bev: {model.fusion: {name: bev}}
  gaussian: {}
  standstill: {job: baseline_eval, planner: {name: standstill}}
  constant_velocity: {job: baseline_eval, planner: {name: constant_velocity}}
  ego_mlp: {job: baseline_eval, planner: {name: ego_mlp}}
  pdm_closed: {job: baseline_eval, planner: {name: pdm_closed}}
  expert: {job: baseline_eval, planner: {name: expert}}
zip:
  head:
    labels: [mlp, cascade]
    model.head: [{name: mlp}, {name: cascade}]
exclude:
  - {variant: [standstill, constant_velocity, ego_mlp, pdm_closed, expert], head: cascade}
# Every run evaluated twice: as planned, and through the cvxpy smoother (eval.postproc: smooth),
# which trains nothing. It joins each plan to the ego's state, what the mlp rows lacked before
# their rollout (HC 19-62 % over seeds: whether the first 0.5 s continues the ego's motion).
evals:
  postproc: {labels: [none, smooth], eval.postproc: [null, smooth]}
seeds: [0, 1, 2]
metrics:
  - {name: epdms, goal: max}
  - {name: pdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [postproc, head]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "Learning at the small scale (2 CPU cores): trained planners beside the baseline planners"
engine: {name: local, jobs: 2}

# Issue 8's evidence: do trained planners learn from their sensors at a budget 2 CPU cores allow?
# Each fusion backend x {mlp, cascade} at the `small` scale, 3 seeds, beside the baseline planners
# on the same filtered test split. results/learning.md is rendered from this sweep's store.
# The opt-in fixes of issue 8 are on (docs/design.md, "Making planners learn at CPU budgets"):
# here the mlp head's direct status path, 10 m output units and plan as offsets from the
# constant-velocity rollout, and the cascade's planning loss at DD's 12 / 40; in the small base
# every map head's learned per-cell prior and LiDAR refinement, and cones and barriers on every
# shoulder. Without the first two and the map's (this file at commit 35097c4) the mlp rows drove
# every scene at the training set's mean speed and every map scored below the no-input prior;
# without the rollout (at 5cf18b2) their seeds' history comfort decided their spread.
#
#   gfexp run sweeps/learning_small.yaml            # resumable: finished runs are skipped
#   gfexp table sweeps/learning_small.yaml
#   gfexp diagnose results/runs/<id>                # anchor choice, map vs prior, per-kind baselines
name: learning_small
base: base/small.yaml
variants:
  flatten:
    model.fusion:
      name: flatten
      # dropout off: at a few hundred steps it only slows learning (and is 24 % of a CPU step)
      params: {dim: 64, n_layer: 2, bev_downsample: 2, embd_pdrop: 0.0, attn_pdrop: 0.0, resid_pdrop: 0.0}
  bev:
    model.fusion:
      name: bev
      params: {dim: 64, bev_size: 20, num_layers: 4, num_heads: 4, num_convs: 2, token_stride: 2,
               image_levels: [1, 2, 3], point_levels: [1, 2, 3]}
  gaussian: {}
  standstill: {job: baseline_eval, planner: {name: standstill}}
  constant_velocity: {job: baseline_eval, planner: {name: constant_velocity}}
  ego_mlp: {job: baseline_eval, planner: {name: ego_mlp}}
  pdm_closed: {job: baseline_eval, planner: {name: pdm_closed}}
  expert: {job: baseline_eval, planner: {name: expert}}
zip:
  head:
    labels: [mlp, cascade]
    model.head:
      - {name: mlp, params: {dim: 64, num_heads: 4, ffn_dim: 256, mlp_hidden: 256,
                             status_to_trajectory: true, xy_scale_m: 10.0, status_rollout: true}}
      # trajectory_weight 0.3 = DD's 12 / 40: the softmax score loss is ~20-50 x DD's focal term, so at
      # DD's 12 the planning loss drowned the map's pull on the shared trunk, and at 12 / 20 the maps
      # stayed under 1.5 x the prior (docs/design.md; sweeps/map_lidar_refine_small.yaml)
      - {name: cascade, params: {stages: 2, num_anchors: 20, dim: 64, ffn_dim: 256, num_heads: 4,
                                 trajectory_weight: 0.3}}
exclude:
  - {variant: [standstill, constant_velocity, ego_mlp, pdm_closed, expert], head: cascade}
# Every run evaluated twice: as planned, and through the cvxpy smoother (eval.postproc: smooth),
# which trains nothing. The mlp rows' seed spread is their history comfort (HC 18-62 % over seeds:
# whether the first 0.5 s continues the ego's motion), which the smoother mostly takes out.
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

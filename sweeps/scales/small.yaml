# The `small` scale of the paper's tables (2 CPU cores), extended by every sweeps/small/*.yaml next
# to its paper-scale file: the small base (sweeps/base/small.yaml: the paper's structure at smaller
# widths, the `small` preset) and the sizes of every component a paper row names, written here once:
# sweeps/learning_small.yaml and head_scorer.yaml extend it too, so a row that is one of their runs
# has its run id and is not trained twice. The gaussian fusion keeps the base's params.
#
# Why `component_params` and not the base: a paper row such as `model.head: {name: mlp}` replaces
# the whole head block, and with it any width the base gave; these params are laid under the block
# of whichever component a row names, so the row's own keys (implicit: false, stages: 3) still win.
# Not a sweep to run alone (it has no rows).
base: ../base/small.yaml
component_params:
  model.fusion:
    # dropout off: at a few hundred steps it only slows learning (and is 24 % of a CPU step)
    flatten: {dim: 64, n_layer: 2, bev_downsample: 2, embd_pdrop: 0.0, attn_pdrop: 0.0, resid_pdrop: 0.0}
    bev: {dim: 64, bev_size: 20, num_layers: 4, num_heads: 4, num_convs: 2, token_stride: 2,
          image_levels: [1, 2, 3], point_levels: [1, 2, 3]}
  model.head:
    # issue 8's opt-in fixes of the mlp head (docs/design.md): without the status path and the 10 m
    # units it drives every scene at the training set's mean speed at this budget, and without the
    # rollout its seeds' history comfort decides their spread (mlp_status_rollout_small.yaml)
    mlp: {dim: 64, num_heads: 4, ffn_dim: 256, mlp_hidden: 256, status_to_trajectory: true, xy_scale_m: 10.0,
          status_rollout: true}
    # trajectory_weight 0.3 = DD's 12 / 40: the softmax score loss is ~20-50 x DD's focal term, so at
    # DD's 12 the planning loss drowned the map's pull on the shared trunk, and at 12 / 20 the maps
    # stayed under 1.5 x the prior (docs/design.md; sweeps/map_lidar_refine_small.yaml)
    cascade: {stages: 2, num_anchors: 20, dim: 64, ffn_dim: 256, num_heads: 4, trajectory_weight: 0.3}
seeds: [0, 1, 2]
engine: {name: local, jobs: 2}  # one thread per run (the local engine shares the cores out)
resources: {cpus: 1, gpus: null}

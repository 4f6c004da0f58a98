# The CPU scale of the paper's tables: the `small` preset (half the paper's resolution on every
# axis, test split filtered as NAVSIM's navtest) and models that keep the paper's structure
# (explicit/implicit branches, 4 encoder blocks, 2-stage cascade over 20 K-means anchors, the ratios
# between Gaussian counts: 512 -> 128) with widths divided by 2 to 4. Backbones have output stride
# 16, so their last stages have the paper preset's sizes (8 x 8 LiDAR cells, 8 x 14 per view) and
# flatten keeps TransFuser's 64 tokens. Every backend samples the backbones' last three levels (as
# the released code). Aim: one run, data included, within 20 minutes on 2 cores (results/learning.md).
name: small
data: {preset: small, train_scenes: 300, val_scenes: 20, test_scenes: 60,
       # cones and barriers on every road's shoulders: without them the filtered split had no
       # static objects for the map to find (issue 8)
       world: {static_density: 3.0}}
model:
  image_backbone: {name: tiny_cnn, params: {width: 16, stem_stride: 2}}
  lidar_backbone: {name: tiny_cnn, params: {width: 16, stem_stride: 2}}
  fusion:
    name: gaussian
    params: {num_gaussians: 128, dim: 64, num_blocks: 4, num_heads: 4, image_levels: [1, 2, 3], point_levels: [1, 2, 3]}
  # trajectory_weight: DD's 12 / 40, the softmax score loss being ~20-50 x DD's focal term; at 12 / 20
  # the cascade's maps stayed under 1.5 x the prior (issue 8, sweeps/map_lidar_refine_small.yaml)
  head: {name: cascade, params: {stages: 2, num_anchors: 20, dim: 64, ffn_dim: 256, num_heads: 4,
                                 trajectory_weight: 0.3}}
  # a learned logit per class and map cell (issue 8): coarse grids cannot draw a 0.5 m centreline,
  # and without it every map scored below each cell's most common training class. And the map
  # refined on its own 0.5 m cells over the LiDAR histogram: a pedestrian or a cone is 1-2 of them,
  # the backends' BEV carries 3.2-4 m of detail (docs/design.md, "Making planners learn")
  map_params: {cell_prior: true, lidar_refine: 64}
# 2 head-only epochs after the joint 6 (issue 8): at 228 joint steps the planning head lags the
# features it trains on (results/learning/frozen_probe.json); re-trained alone on the frozen rest,
# gaussian + mlp went from 75.1 to 78.7 EPDMS (sweeps/head_epochs_small.yaml), each head epoch
# about a third of a joint one
train: {epochs: 6, head_epochs: 2, batch_size: 16, warmup_epochs: 1, lr: 6.0e-4, weight_decay: 1.0e-4}

# The paper's main setting (Sec. 4.2): ResNet34 image and LiDAR backbones, 512 Gaussians of width
# 128, 4 encoder blocks, a 2-stage cascade over 20 K-means anchors, AdamW at 6e-4 with weight decay
# 1e-4 and cosine decay over 50 epochs, at the `paper` preset of the synthetic world. Meant for a GPU.
name: paper
data: {preset: paper, train_scenes: 4000, val_scenes: 200, test_scenes: 1000}
model:
  image_backbone: {name: resnet34}
  lidar_backbone: {name: resnet34}
  fusion: {name: gaussian, params: {num_gaussians: 512, dim: 128, num_blocks: 4, explicit: true, implicit: true}}
  head: {name: cascade, params: {stages: 2, num_anchors: 20}}
train: {epochs: 50, batch_size: 64, lr: 6.0e-4, weight_decay: 1.0e-4}

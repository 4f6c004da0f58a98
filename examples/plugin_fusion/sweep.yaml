# The plugin's backend beside a built-in one, trained and evaluated end to end at the tiny preset.
# Needs `pip install ./examples/plugin_fusion` first (gfexp finds it through its entry point).
name: plugin_fusion
base:
  name: plugin_fusion
  data: {preset: tiny, train_scenes: 8, val_scenes: 4, test_scenes: 4}
  model:
    head: {name: mlp}
    map_head: true
  train: {epochs: 1, batch_size: 4, max_steps_per_epoch: 2, warmup_epochs: 0}
grid:
  model.fusion.name: [lidar_only, bev]
metrics: [{name: epdms, goal: max}, {name: pdms, goal: max}]
table: {rows: [model.fusion.name], metrics: [epdms, pdms]}

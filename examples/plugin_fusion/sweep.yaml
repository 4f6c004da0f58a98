# The plugin's backend beside a built-in one, trained and evaluated end to end at the tiny preset.
# Needs `pip install ./examples/plugin_fusion` first (gfexp finds it through its entry point).
#
#   gfexp run examples/plugin_fusion/sweep.yaml
name: plugin_fusion
base:
  name: plugin_fusion
  data: {preset: tiny, train_scenes: 8, val_scenes: 2, test_scenes: 4}
  model: {head: {name: mlp}}
  train: {epochs: 1, batch_size: 4, max_steps_per_epoch: 4, warmup_epochs: 0}
variants:
  lidar_only: {model.fusion: {name: lidar_only, params: {dim: 64}}}       # the plugin
  bev: {model.fusion: {name: bev, params: {dim: 64, bev_size: 32, num_layers: 1, num_convs: 1}}}
metrics: [{name: epdms, goal: max}, {name: pdms, goal: max}]
table: {rows: [variant], metrics: [epdms, pdms], extras: [params_m], scale: {epdms: 100, pdms: 100}, digits: 1}

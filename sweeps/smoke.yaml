# The README's main job: the three fusion backends x {mlp, cascade} planning heads at the tiny
# preset, one seed, trained and evaluated end to end on a generated tiny dataset (CPU), then the
# table rendered from the store. Aim: under 10 minutes on 2 CPU cores.
#
#   gfexp run sweeps/smoke.yaml --dry-run     # the 6 runs, their ids and overrides
#   gfexp run sweeps/smoke.yaml               # train + evaluate; skips runs already done
#   gfexp table sweeps/smoke.yaml --format latex
#
# The backends are shrunk (width 64, one or two blocks) so that a CPU run takes about a minute;
# each keeps its own structure, so the table is a check of the pipeline, not of the paper.
name: smoke
base:
  name: smoke
  job: train_eval_cost  # train, evaluate, then count FLOPs and time one inference forward
  data: {preset: tiny, train_scenes: 12, val_scenes: 2, test_scenes: 6}
  train: {epochs: 1, batch_size: 4, warmup_epochs: 0, max_steps_per_epoch: 6}
variants:
  flatten: {model.fusion: {name: flatten, params: {dim: 64, n_layer: 1}}}
  bev: {model.fusion: {name: bev, params: {dim: 64, bev_size: 32, num_layers: 1, num_convs: 1}}}
  gaussian: {model.fusion: {name: gaussian, params: {dim: 64, num_gaussians: 128, num_blocks: 2}}}
zip:
  head:
    labels: [mlp, cascade]
    model.head: [{name: mlp}, {name: cascade, params: {dim: 64, ffn_dim: 128, num_heads: 4}}]
seeds: [0]
metrics:
  - {name: epdms, goal: max}
  - {name: pdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head]
  metrics: [epdms, pdms]
  extras: [params_m, flops_g, latency_ms]
  scale: {epdms: 100, pdms: 100}  # the paper's percent
  digits: 1
  caption: "Smoke sweep (tiny preset, 1 seed): EPDMS and PDMS per fusion backend and planning head"
engine: {name: local, jobs: 1}

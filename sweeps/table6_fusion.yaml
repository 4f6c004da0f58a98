# Table 6 of the paper: flatten (TransFuser), dense BEV and Gaussian fusion under the same
# backbones and head; parameters, FLOPs (MACs, the paper's convention), map mIoU, EPDMS, latency.
name: table6_fusion
base: base/paper.yaml
# The cost extras (macs_g: the paper's GFLOPs; latency_ms at batch 1) are measured by `gfexp run`
# after training, once per run, as a record of their own (gfexp.eval.cost): the runs are plain
# train_eval runs, shared with every other sweep that trains the same models.
variants:
  flatten:  {model.fusion: {name: flatten}, model.head: {name: mlp}}
  bev:      {model.fusion: {name: bev}, model.head: {name: mlp}}
  gaussian: {model.head: {name: mlp}}
seeds: [0, 1, 2]
metrics:
  - {name: miou, goal: max}
  - {name: epdms, goal: max}
table:
  rows: [variant]
  metrics: [miou, epdms]
  extras: [params_m, macs_g, latency_ms]
  paper: ../baselines/paper.yaml#table6_fusion
  reference: flatten  # Δ vs TransFuser's flatten fusion (paired bootstrap, 95 %)
  scale: {epdms: 100}
  digits: 2
  caption: "Fusion methods with the same backbones and head"
engine: {name: local, jobs: 1}
resources: {cpus: 8, gpus: 1}

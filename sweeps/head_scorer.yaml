# The planning head as one axis on the small base (Gaussian fusion): TransFuser's mlp, the paper's
# cascade, and the scorer head (issue 13 item 3) over a fixed 64-trajectory vocabulary scored
# offline (Hydra-MDP; cached once under the train split's scores/) and over 64 refined proposals
# scored online in every training step (the released code; its seconds per step are the curve
# train/score_targets_s). The mlp and cascade rows are learning_small's gaussian rows, run for
# run (same params from scales/small.yaml, same base), so they train once between the two sweeps.
#   gfexp run sweeps/head_scorer.yaml && gfexp table sweeps/head_scorer.yaml
name: head_scorer
extends: [scales/small.yaml]
zip:
  head:
    labels: [mlp, cascade, scorer, scorer_refined]
    model.head:
      - {name: mlp}
      - {name: cascade}
      - {name: scorer, params: {proposals: vocabulary, num_proposals: 64, dim: 64, ffn_dim: 256, num_heads: 4}}
      - {name: scorer, params: {proposals: refined, num_proposals: 64, dim: 64, ffn_dim: 256, num_heads: 4}}
seeds: [0, 1, 2]
metrics:
  - {name: epdms, goal: max}
  - {name: pdms, goal: max}
  - {name: nc, goal: max}
  - {name: dac, goal: max}
  - {name: ep, goal: max}
table:
  rows: [head]
  metrics: [epdms, pdms, nc, dac, ep]
  extras: [params_m]
  reference: cascade
  scale: {epdms: 100, pdms: 100, nc: 100, dac: 100, ep: 100}
  digits: 1
  caption: "Planning heads on Gaussian fusion at the small scale (2 CPU cores): mlp, cascade, scorer"
engine: {name: local, jobs: 2}

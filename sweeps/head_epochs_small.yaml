# The planning head re-trained alone on the frozen rest after the joint epochs (train.head_epochs):
# results/learning/frozen_probe.json found gaussian + mlp's trained head 0.78 m off the expert
# (test L1) where a head trained on its frozen final features gets 0.43-0.48 m, so the head lags
# the features it is trained with. On those frozen features, re-training the trained head for 38 /
# 76 / 229 steps (1 / 2 / 6 epochs) gave 0.64 / 0.52 / 0.43 m; flatten's 0.48 -> 0.43 at 76.
# Two head epochs cost a third of a joint epoch each (no backward through the trunk, no map).
# Rows: learning_small's mlp rows with 2 head epochs. Seeds 0 / 1 / 2, EPDMS, without them
# (learning_small) in brackets:
#   gaussian + mlp  82.9 / 75.8 / 77.3 = 78.7 +- 3.8   (75.0 / 75.8 / 74.7 = 75.1 +- 0.6)
#   flatten + mlp   82.5 / 80.2 / 80.9 = 81.2 +- 1.2   (79.6 / 80.1 / 79.8 = 79.8 +- 0.2)
# gaussian + mlp now clears the ego-MLP by 6.4 (criterion: 5) but spreads 3.8 (criterion: 3). HC
# fell on two seeds (gaussian 2: 62 -> 37 %, flatten 1: 62 -> 43 %). mIoU unchanged (the map is
# frozen by then). Runs at 68046e1: gaussian 15.7-18.3 min, flatten 9.6-10.0, two at once on the
# 2-core AMD EPYC.
# Since 302742f the small base sets head_epochs: 2, so these 6 runs are also learning_small's
# flatten + mlp and gaussian + mlp rows (same ids); this file keeps the pilot's record.
#   gfexp run sweeps/head_epochs_small.yaml
name: head_epochs_small
extends: [scales/small.yaml]
variants:
  gaussian: {}
  flatten: {model.fusion: {name: flatten}}
zip:
  head:
    labels: [mlp_head2]
    model.head: [{name: mlp}]
    train.head_epochs: [2]
seeds: [0, 1, 2]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head]
  metrics: [epdms, miou]
  scale: {epdms: 100, miou: 100}
  digits: 1
  caption: "The mlp head re-trained alone for 2 epochs after the joint 6 (small scale, 3 seeds)"
engine: {name: local, jobs: 2}

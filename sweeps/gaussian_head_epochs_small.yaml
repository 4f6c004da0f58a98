# Does a longer head-only phase narrow gaussian + mlp's spread over seeds? (docs/design.md, "What
# issue 8's criteria still need", item 2.) With the small base's 2 head epochs (learning_small's
# runs, id for id) gaussian + mlp scores 82.9 / 75.8 / 77.3 = 78.7 +- 3.8 EPDMS, over the std bound
# of 3. On the frozen features of seed 0, re-training the head for 2 / 6 epochs' steps gave 0.52 /
# 0.43 m test L1 (results/learning/frozen_probe.json). Each head epoch re-runs the frozen trunk, a
# third of a joint epoch, so 4 of them add about 1.6 min to a gaussian run (17-18 min at 2).
# Result (runs at 22907c3, seeds 0 / 1 / 2, EPDMS): 4 head epochs 82.5 / 76.9 / 78.7 = 79.3 +- 2.9
# (NC 95.8 / 92.5 / 93.3 %), against 78.7 +- 3.8 at 2: the std bound met by 0.1, the margin over
# the ego-MLP +7.0; mIoU unchanged (62.8-63.6 %). 16.6 / 17.8 / 16.4 min a run (two at once, the
# third alone) + 1.2 min of data. Not in the small base: one recipe means retraining the table,
# and gaussian + cascade (17.6-19.2 min at 2) would pass 20 minutes.
#   gfexp run sweeps/gaussian_head_epochs_small.yaml
name: gaussian_head_epochs_small
extends: [scales/small.yaml]
variants:
  gaussian: {model.head: {name: mlp}}
zip:
  head_epochs:
    labels: [head2, head4]
    train.head_epochs: [2, 4]
seeds: [0, 1, 2]
metrics:
  - {name: epdms, goal: max}
  - {name: miou, goal: max}
table:
  rows: [variant]
  columns: [head_epochs]
  metrics: [epdms]
  scale: {epdms: 100}
  digits: 1
  caption: "gaussian + mlp with 2 or 4 head-only epochs after the joint 6 (small scale, 3 seeds)"
engine: {name: local, jobs: 2}

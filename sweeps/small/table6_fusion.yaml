# Table 6 at the small scale: the rows of sweeps/table6_fusion.yaml on sweeps/scales/small.yaml.
# Its runs are learning_small's flatten / bev / gaussian + mlp runs (the same ids: nothing new
# trains); `gfexp run` only measures their MACs and latency, a few seconds per run.
#   gfexp run sweeps/small/table6_fusion.yaml
name: table6_fusion_small
extends: [../table6_fusion.yaml, ../scales/small.yaml]
table:
  caption: "Fusion methods with the same backbones and head (small scale, 2 CPU cores)"

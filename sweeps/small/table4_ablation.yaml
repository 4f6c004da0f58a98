# Table 4 at the small scale: the rows of sweeps/table4_ablation.yaml on sweeps/scales/small.yaml.
# The agent head is the one row whose size is not a component's: its decoder gets the small widths
# here. transfuser, gaussian_explicit_implicit and gaussian_full are runs of learning_small.
# CPU (estimated from learning_small's runs, one core each): about 5.6 core-hours for the 18 runs (9
# to 26 min each), 2.5 h of them learning_small's; 3.2 h new. Two at once on the 2-core machine:
# about 2.8 h of it, inside issue 9's 4 hours per table.
#   gfexp run sweeps/small/table4_ablation.yaml          # resumable; python results/collect_tables.py
name: table4_ablation_small
extends: [../table4_ablation.yaml, ../scales/small.yaml]
variants:
  gaussian_full_agent: {model.agent_params: {dim: 64, num_heads: 4, ffn_dim: 256, mlp_hidden: 256}}
table:
  caption: "Ablation of GaussianFusion's components (EPDMS, small scale, 2 CPU cores)"

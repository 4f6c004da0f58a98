# NAVSIM agent config for a gfexp run: copy to navsim/planning/script/config/common/agent/gfexp_agent.yaml
# and run e.g. run_pdm_score.py agent=gfexp_agent agent.checkpoint_path=/path/to/run/checkpoint.pt
# (gfexp/integrations/navsim_agent.py, docs/navsim.md).
_target_: gfexp.integrations.navsim_agent.GfexpAgent
_convert_: 'all'

checkpoint_path: ???   # a gfexp run's checkpoint.pt (its config.yaml beside it)
config_path: null      # another experiment YAML instead of the run's config.yaml
device: cpu            # cpu | cuda
postproc: null         # a registered gfexp post-processor; null: the run's eval.postproc

trajectory_sampling:
  _target_: nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling
  _convert_: 'all'
  time_horizon: 4
  interval_length: 0.5

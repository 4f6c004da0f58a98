"""gfexp: ablation and experiment orchestration for multi-sensor end-to-end driving planners."""

__version__ = "0.1.0"

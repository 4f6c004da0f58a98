"""The inference cost of a planner: GFLOPs, GMACs and latency of one forward at batch 1.

Cost depends on a config's shapes, not on its weights, so a fresh planner and a random sample at the
config's preset measure it. Two callers: the `train_eval_cost` job (gfexp.runner) measures it right
after training, into the run's own `metrics.json`; `gfexp run` measures it afterwards for a table
that shows cost (`table.extras`) of runs trained without it (`record_costs` in
gfexp.eval.commands), as a record of its own (`gfexp.eval.records.cost_definition`), so a table of
costs never retrains a model some other sweep trained already.
"""

from __future__ import annotations


def inference_cost(cfg, *, runs: int = 20) -> dict[str, float]:
    """`flops_g` (2 x MACs), `macs_g` (the paper's "GFLOPs") and the latency figures of
    `gfexp.eval.latency.latency_metrics` (the median at 1 thread as `latency_ms`, at every core as
    `latency_ms_nt`, with the machine's load and whether either was measured under load)."""
    from gfexp.data.contract import Preset, collate, random_sample
    from gfexp.eval.flops import count_flops
    from gfexp.eval.latency import latency_metrics

    planner = fresh_planner(cfg).eval()
    feats, _ = collate([random_sample(Preset.get(cfg.data.preset), seed=cfg.seed)])
    flops = count_flops(planner, feats, build_map=False)
    return {"flops_g": flops.gflops, "macs_g": flops.gmacs,
            **latency_metrics(planner, feats, warmup=3, runs=runs)}


def fresh_planner(cfg):
    """The configured Planner with fresh weights (parameter counts and FLOPs need no training)."""
    from gfexp.data.contract import Preset
    from gfexp.models.planner import build_planner

    return build_planner(cfg.model, Preset.get(cfg.data.preset))


def trainable_params_m(cfg) -> float:
    return sum(p.numel() for p in fresh_planner(cfg).parameters() if p.requires_grad) / 1e6

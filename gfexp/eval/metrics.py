"""Split metrics beyond the PDM aggregates, registered in METRIC.

A metric entry is a function `(rows: list[ScoreRow]) -> dict[str, float]` over the scored scenes
of a split; `eval.metrics` lists the entries a run computes, and their figures join `metrics.json`
(so a sweep's table can show them). Plugins register more with `@METRIC.register(name)`.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Sequence

import numpy as np

from gfexp.registry import METRIC

MULTIPLIERS = ("nc", "dac", "ddc", "tlc")  # EPDMS's multiplicative sub-metrics


@METRIC.register("per_scenario")
def per_scenario(rows: Sequence) -> dict[str, float]:
    """EPDMS and PDMS per scenario kind (`epdms/merge`, ...): the multi-ability view of a run."""
    groups = defaultdict(list)
    for row in rows:
        groups[row.scenario].append(row)
    out = {}
    for kind, group in sorted(groups.items()):
        out[f"epdms/{kind}"] = float(np.mean([r.epdms for r in group]))
        out[f"pdms/{kind}"] = float(np.mean([r.pdms for r in group]))
        out[f"scenes/{kind}"] = float(len(group))
    return out


@METRIC.register("failures")
def failure_rates(rows: Sequence) -> dict[str, float]:
    """Share of scenes where each multiplicative sub-metric is below 1 (`fail/nc`, ...): what sinks
    a planner's score, before the weighted terms."""
    if not rows:
        return {}
    return {f"fail/{m}": float(np.mean([getattr(r, m) < 1.0 for r in rows])) for m in MULTIPLIERS}


def extra_metrics(names: Sequence[str], rows: Sequence) -> dict[str, float]:
    """The figures of every METRIC entry in `names` (config key `eval.metrics`)."""
    out = {}
    for i, name in enumerate(names):
        out.update(METRIC.get(name, key=f"eval.metrics[{i}]")(rows))
    return out

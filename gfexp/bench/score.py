"""`gfexp bench score`: scenes scored per second per core, every sub-metric included.

The scenes are the world's own episodes (every scenario kind, generated before timing); the plans
are the expert's logs with a seeded lateral and longitudinal perturbation, so collisions, lane
departures and comfort violations all occur. "Per core" is scenes over the process CPU time,
which counts every thread (BLAS included), so the figure does not depend on machine load; the
wall-clock rate is reported beside it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gfexp.bench import Figure


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=3, help="episodes per scenario kind (2 scenes each)")
    parser.add_argument("--repeat", type=int, default=2, help="timed passes over the scenes")
    parser.add_argument("--chunk", type=int, default=16, help="scenes per batched tracker call")


def perturbed_plans(records, seed: int = 0) -> np.ndarray:
    """Expert plans [S, 8, 3] with a smooth random lateral drift and speed change."""
    from gfexp.eval.pdm import human_plan

    rng = np.random.default_rng(seed)
    plans = np.stack([human_plan(r) for r in records])
    t = np.arange(1, 9) / 8.0
    plans[..., 1] += rng.normal(0, 1.0, (len(records), 1)) * t**2
    plans[..., 0] *= rng.uniform(0.7, 1.3, (len(records), 1))
    return plans


def run(args: argparse.Namespace) -> list[Figure]:
    from gfexp.eval.config import ScorerConfig
    from gfexp.eval.pdm import score_split
    from gfexp.registry import SCENARIO
    from gfexp.world.scenarios import generate_episode

    records = [r for kind in SCENARIO.names() for seed in range(args.seeds)
               for r in generate_episode(kind, seed, samples=2)]
    plans = perturbed_plans(records)
    cfg = ScorerConfig()
    score_split(records[:4], plans[:4], config=cfg)  # warm caches (S-G matrices, imports)
    cpu, wall = time.process_time(), time.perf_counter()
    for _ in range(args.repeat):
        rows = score_split(records, plans, config=cfg, chunk=args.chunk)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    n = len(records) * args.repeat
    mean = float(np.mean([r.epdms for r in rows]))
    return [
        Figure("score/scenes_per_s", n / cpu, "scenes/s/core", None,
               f"{len(records)} scenes x {args.repeat}, 17 trajectories each; mean EPDMS {mean:.3f}"),
        Figure("score/scenes_per_s_wall", n / wall, "scenes/s", None, "wall clock, this machine's load"),
    ]

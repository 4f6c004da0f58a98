"""What online score targets cost the refined `scorer` head per training step (issue 13 item 3).

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python results/scorer_cost.py targets 16 64   # B samples x K proposals
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python results/scorer_cost.py step scorer_refined   # a head_scorer row

`targets`: a batch of B tokens x K proposals (the K-means vocabulary, moved by noise as refined
proposals are) through `OnlineScores`, what the loss does each step; median of 5 after a warm-up.
`step`: three training steps (batch 16) of a `sweeps/head_scorer.yaml` row, seed 0, on 32 unfiltered
small-preset scenes: `train/score_targets_s` beside the whole step. Data go to a temporary folder.
"""

from __future__ import annotations

import csv
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

from gfexp.data.anchors import kmeans_anchors
from gfexp.data.dataset import SampleDataset
from gfexp.data.sources.synthetic import GeneratorConfig, generate
from gfexp.eval.candidate_scores import OnlineScores, with_headings


def dataset(preset: str, scenes: int) -> SampleDataset:
    root = Path(tempfile.mkdtemp())
    return SampleDataset(generate(GeneratorConfig(preset=preset, scenes=scenes, filter=None), root, jobs=1, quiet=True))


def targets(b: int, k: int) -> None:
    ds = dataset("tiny", b)
    trajs = np.stack([ds[i][1].trajectory[:, :2].numpy() for i in range(len(ds))])
    spread = np.concatenate([trajs + d for d in np.linspace(-2, 2, 8)[:, None, None]])  # >= k to cluster
    vocab = with_headings(kmeans_anchors(spread, k))
    rng, source, times = np.random.default_rng(0), OnlineScores(ds.record), []
    for _ in range(6):
        tokens = list(rng.choice(ds.tokens, b, replace=False))
        source(tokens, vocab[None] + rng.normal(0, 0.3, (b, k, 8, 3)) * [1, 1, 0.05])
        times.append(source.last_seconds)
    print(f"B={b} K={k}: online targets {statistics.median(times[1:]):.3f} s/step "
          f"(median of 5 after a warm-up; all {', '.join(f'{t:.3f}' for t in times)})")


def step(label: str) -> None:
    from gfexp.models.config import PlannerConfig
    from gfexp.sweep import load_sweep
    from gfexp.train import train
    from gfexp.train_config import TrainConfig

    run = next(r for r in load_sweep("sweeps/head_scorer.yaml").runs
               if r.axes["head"] == label and str(r.axes["seed"]) == "0")
    ds, out = dataset("small", 32), Path(tempfile.mkdtemp()) / "run"
    cfg = TrainConfig(**{**run.config["train"], "epochs": 1, "max_steps_per_epoch": 3, "warmup_epochs": 0,
                         "trackers": ["csv"]})
    train(PlannerConfig(**run.config["model"]), cfg, ds, out, device="cpu")
    rows = list(csv.DictReader(open(out / "scalars.csv")))
    get = lambda name: [float(r["value"]) for r in rows if r["name"] == name]  # noqa: E731
    speeds = get("train/samples_per_s")
    for s, sps in zip(get("train/score_targets_s") or [0.0] * len(speeds), speeds):
        print(f"{label}: step {cfg.batch_size / sps:.2f} s, of which score targets {s:.3f} s "
              f"({100 * s * sps / cfg.batch_size:.0f} %)")


if __name__ == "__main__":
    if sys.argv[1:2] == ["targets"]:
        targets(int(sys.argv[2]), int(sys.argv[3]))
    else:
        step(sys.argv[2] if len(sys.argv) > 2 else "scorer_refined")

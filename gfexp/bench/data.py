"""`gfexp bench data`: synthetic samples generated per second on one core, at both presets.

Times the whole per-sample pipeline in one process (episode simulation, LiDAR ray casting, camera
rendering, rasters, encoding and writing to disk), so the figure is what `gfexp data generate`
achieves per worker process. Aim: tiny >= 100/s, paper >= 5/s.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from gfexp.bench import Figure

AIMS = {"tiny": 100.0, "paper": 5.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--presets", default="tiny,paper", help="comma-separated presets to measure")
    parser.add_argument("--scenes-tiny", type=int, default=40)
    parser.add_argument("--scenes-paper", type=int, default=4)
    parser.add_argument("--seed", type=int, default=12345, help="a seed no cached dataset uses")


def measure(preset: str, scenes: int, seed: int) -> tuple[float, int]:
    """Samples per second on one core for `scenes` fresh episodes; returns (rate, samples)."""
    import torch

    from gfexp.data.synthetic import GeneratorConfig, generate

    torch.set_num_threads(1)
    cfg = GeneratorConfig(preset=preset, split="train", scenes=scenes, seed=seed)
    with tempfile.TemporaryDirectory() as root:
        generate(GeneratorConfig(preset=preset, split="train", scenes=1, seed=seed + 1), root, jobs=1, quiet=True)
        start = time.perf_counter()
        generate(cfg, root, jobs=1, quiet=True)
        elapsed = time.perf_counter() - start
    samples = scenes * cfg.samples_per_scene
    return samples / elapsed, samples


def run(args: argparse.Namespace) -> list[Figure]:
    figures = []
    for preset in args.presets.split(","):
        scenes = getattr(args, f"scenes_{preset}")
        rate, n = measure(preset, scenes, args.seed)
        figures.append(Figure(f"data/{preset}/samples_per_s", rate, "samples/s/core",
                              note=f"{n} samples, aim >= {AIMS[preset]:g}"))
    return figures

"""`gfexp bench data`: synthetic samples generated per second on one core, at both presets.

Times the whole per-sample pipeline in one single-threaded process (episode simulation, LiDAR ray
casting, camera rendering, rasters, encoding and writing to disk), so the figure is what one
`gfexp data generate` worker achieves. The clock is the process's CPU time, which is what "per core"
means and stays honest on a shared machine; wall time is reported beside it. Aim: tiny >= 100/s,
paper >= 5/s.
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


def measure(preset: str, scenes: int, seed: int) -> tuple[float, float, int]:
    """Samples per CPU-second and per wall-second for `scenes` fresh episodes, and the sample count."""
    import torch

    from gfexp.data.sources.synthetic import GeneratorConfig, generate  # the world's generator itself

    torch.set_num_threads(1)
    cfg = GeneratorConfig(preset=preset, split="train", scenes=scenes, seed=seed)
    with tempfile.TemporaryDirectory() as root:
        generate(GeneratorConfig(preset=preset, split="train", scenes=1, seed=seed + 1), root, jobs=1, quiet=True)
        cpu, wall = time.process_time(), time.perf_counter()
        generate(cfg, root, jobs=1, quiet=True)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    samples = scenes * cfg.samples_per_scene
    return samples / cpu, samples / wall, samples


def run(args: argparse.Namespace) -> list[Figure]:
    figures = []
    for preset in args.presets.split(","):
        scenes = getattr(args, f"scenes_{preset}")
        rate, wall_rate, n = measure(preset, scenes, args.seed)
        figures.append(Figure(f"data/{preset}/samples_per_s", rate, "samples/s/core",
                              note=f"{n} samples, {wall_rate:.1f}/s wall, aim >= {AIMS[preset]:g}"))
    return figures

"""`gfexp bench orchestration`: what the orchestration costs beyond the runs' own work.

Figures:
    orchestration/overhead_s_per_run   wall time of a local-engine sweep of `--runs` runs that each
                                       sleep `--sleep-s`, minus the sleeping, per run (aim < 1 s)
    orchestration/runner_startup_s     a fresh `python -c "import gfexp.runner, gfexp.config"`:
                                       the part of the overhead spent importing (torch included,
                                       since the `train:` block's config class lives in gfexp.train)
    orchestration/scan_10k_s           resume scan (every run's status) of a store of `--scan-n`
                                       run directories (aim < 2 s at 10,000)
    orchestration/index_10k_s          rebuilding the sqlite index of that store
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gfexp.bench import Figure
from gfexp.registry import JOB
from gfexp.io import write_json
from gfexp.store import Store


@JOB.register("bench_sleep")
def bench_sleep(cfg, run_dir: Path) -> dict[str, float]:
    """The benchmark's run: sleep `cfg.train.max_steps_per_epoch` milliseconds, nothing else."""
    time.sleep((cfg.train.max_steps_per_epoch or 0) / 1000)
    return {"slept_ms": float(cfg.train.max_steps_per_epoch or 0)}


bench_sleep.uses_components = False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=6, help="runs in the overhead sweep (default 6)")
    parser.add_argument("--sleep-s", type=float, default=0.2, help="each run's own work (default 0.2)")
    parser.add_argument("--scan-n", type=int, default=10_000, help="run directories to scan (default 10000)")


def overhead_per_run(runs: int, sleep_s: float, root: Path) -> float:
    """Seconds per run beyond its own work, for a sequential (jobs 1) local-engine sweep."""
    from gfexp.engine.base import Monitor
    from gfexp.engine.local import LocalEngine
    from gfexp.sweep import load_sweep

    sweep = load_sweep({
        "name": "bench_orchestration",  # a dict has no file stem to name it
        "imports": ["gfexp.bench.orchestration"],
        "base": {"job": "bench_sleep", "train": {"max_steps_per_epoch": max(1, round(sleep_s * 1000))}},
        "seeds": list(range(runs)),
    }, file="<bench orchestration>")
    store = Store(root)
    start = time.perf_counter()
    for run in sweep.runs:
        store.prepare(run.id, run.config)
    results = LocalEngine(jobs=1).execute(sweep.runs, store, Monitor(runs, desc="overhead", every_s=60))
    wall = time.perf_counter() - start
    failed = [r for r in results if r.state != "done"]
    if failed:
        raise RuntimeError(f"benchmark run failed: {failed[0].error}")
    return (wall - runs * sleep_s) / runs


def runner_startup() -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import gfexp.runner, gfexp.config"], check=True)
    return time.perf_counter() - start


def make_store(root: Path, n: int) -> Store:
    """n finished run directories (status + metrics), as a long-lived store would hold."""
    store = Store(root)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        run_dir = root / f"{i:016x}"
        run_dir.mkdir()
        write_json(run_dir / "status.json", {"state": "done", "attempts": 1, "duration_s": 1.0})
        write_json(run_dir / "metrics.json", {"epdms": 0.8, "pdms": 0.85})
    return store


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def run(args: argparse.Namespace) -> list[Figure]:
    with tempfile.TemporaryDirectory(prefix="gfexp-bench-") as tmp:
        overhead = overhead_per_run(args.runs, args.sleep_s, Path(tmp) / "overhead")
        startup = runner_startup()
        store = make_store(Path(tmp) / "scan", args.scan_n)
        scan = timed(lambda: sum(1 for e in store.scan() if e.state != "done"))
        index = timed(store.rebuild_index)
    tag = f"{args.scan_n // 1000}k" if args.scan_n % 1000 == 0 else str(args.scan_n)
    return [
        Figure("orchestration/overhead_s_per_run", overhead, "s",
               note=f"{args.runs} runs of {args.sleep_s:g} s, local engine, jobs 1"),
        Figure("orchestration/runner_startup_s", startup, "s", note="fresh interpreter importing the runner"),
        Figure(f"orchestration/scan_{tag}_s", scan, "s", note=f"status of {args.scan_n} run directories"),
        Figure(f"orchestration/index_{tag}_s", index, "s", note="sqlite index rebuilt from the directories"),
    ]

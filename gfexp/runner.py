"""Execute one run in its directory: `python -m gfexp.runner RUN_DIR` (a fresh process per run).

Reads `RUN_DIR/config.yaml`, imports the config's plugins, records the environment, seeds, calls
the JOB registry entry named by `cfg.job`, checks its metrics and writes `metrics.json`, then
`status.json` (done, or failed with the traceback). Exit status 0 done, 1 failed.

Built-in jobs: `train_eval` (the default: gfexp.train.train, then gfexp.eval.commands.evaluate,
plus `params_m`), `train_eval_cost` (the same, plus `flops_g`, `macs_g` and `latency_*`) and
`baseline_eval` (the config's `planner:` block, a PLANNER entry: fitted on the train split if it
learns, then scored on `cfg.eval.split` by gfexp.eval.planners.evaluate_planner; no model is built).

A job is `fn(cfg: ExperimentConfig, run_dir: Path) -> dict[str, float]`, registered with
`@JOB.register(name)`. It may write more files into `run_dir` (`scenes.csv`, `checkpoint.pt`).
A job that builds no model components sets `fn.uses_components = False`, so sweeps using it are not
checked against the model registries (test jobs); `fn.uses_model = False` skips only the `model:`
components, and `fn.uses_planner = True` makes the `planner:` block required and checked.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import platform
import random
import socket
import sys
import traceback
from pathlib import Path

from gfexp.allocator import keep_freed_memory
from gfexp.errors import UserError
from gfexp.registry import JOB
from gfexp.io import stale_temps, write_json
from gfexp.store import REPAIR_HINT, Store, _is_run_id, now_iso

if __name__ == "__main__":
    # `python -m gfexp.runner` executes this file as `__main__`; hand over to the real module at
    # once, or the job below would be registered twice (once per module object).
    from gfexp.runner import main as _main

    sys.exit(_main())

VERSIONED = ("gfexp", "torch", "numpy", "scipy", "pydantic", "shapely", "cvxpy", "ray")


@JOB.register("train_eval")
def train_eval(cfg, run_dir: Path) -> dict[str, float]:
    """The default job: train the planner, then evaluate its checkpoint on `cfg.eval.split`."""
    from gfexp.eval.commands import evaluate
    from gfexp.eval.cost import trainable_params_m
    from gfexp.train import train

    result = train(cfg.model, cfg.train, cfg.data, run_dir, scorer=cfg.eval)  # resumes from run_dir's checkpoint
    metrics = evaluate(cfg, result.checkpoint, run_dir, split=cfg.eval.split)
    return {**metrics, "params_m": trainable_params_m(cfg)}


@JOB.register("train_eval_cost")
def train_eval_cost(cfg, run_dir: Path) -> dict[str, float]:
    """`train_eval`, plus the inference cost for tables that show it: `flops_g`, `macs_g`, `latency_*`
    (gfexp.eval.cost), measured on the machine that trained it."""
    from gfexp.eval.cost import inference_cost

    return {**train_eval(cfg, run_dir), **inference_cost(cfg)}


@JOB.register("baseline_eval")
def baseline_eval(cfg, run_dir: Path) -> dict[str, float]:
    """A baseline planner as a sweep row: fit it (ego_mlp), plan and score `cfg.eval.split`, writing
    the same `metrics.json` / `scenes.csv` as a trained run (plus `params_m`)."""
    from gfexp.eval.planners import evaluate_planner

    return evaluate_planner(cfg, run_dir, split=cfg.eval.split)


baseline_eval.uses_model = False
baseline_eval.uses_planner = True


def environment() -> dict:
    """Versions, host and device of this run; no heavy import (versions come from metadata)."""
    versions = {}
    for dist in VERSIONED:
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    return {
        "python": sys.version.split()[0], "platform": platform.platform(), "host": socket.gethostname(),
        "pid": os.getpid(), "started": now_iso(), "versions": versions,
        "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES"),
        # CPU threads per run (the local engine shares the cores out) and the precision training
        # runs in: autocast is CUDA-only (`train.amp`), so CPU runs are fp32
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "cpu_count": os.cpu_count(),
        "cpu_precision": "float32",
        "allocator": keep_freed_memory(),  # glibc keeps freed blocks for reuse (gfexp/allocator.py)
        "git_commit": os.environ.get("GFEXP_GIT_COMMIT") or _git_commit(),
    }


def _git_commit() -> str | None:
    from gfexp.engine.base import git_commit

    return git_commit()


def _device() -> str:
    """The device the job used, if it imported torch (never imported here just to ask)."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        return f"cuda: {torch.cuda.get_device_name(0)}"
    return "cpu"


def seed_everything(seed: int) -> None:
    """Seed what is already loaded; jobs seed torch themselves (importing it here costs seconds)."""
    random.seed(seed)
    if "numpy" in sys.modules:
        sys.modules["numpy"].random.seed(seed % 2**32)
    if "torch" in sys.modules:
        sys.modules["torch"].manual_seed(seed)


def check_metrics(metrics) -> dict[str, float]:
    """A flat {name: finite float}; NaN or inf fails the run (a diverged run is not a result)."""
    if not isinstance(metrics, dict):
        raise TypeError(f"a job must return a dict of metrics, got {type(metrics).__name__}")
    out = {}
    for name, value in metrics.items():
        value = float(value)
        if not math.isfinite(value):
            raise FloatingPointError(f"metric '{name}' is {value}")
        out[str(name)] = value
    return out


def execute(run_dir: Path) -> int:
    """Run the job of `run_dir` and record the outcome. Returns the exit status."""
    from gfexp.config import load_experiment

    run_dir = Path(run_dir)
    store = Store(run_dir.parent)
    print(f"--- gfexp.runner {run_dir.name} attempt started {now_iso()}", flush=True)
    try:
        _check_folder(store, run_dir)
        env = environment()
        write_json(run_dir / "env.json", env)
        # Validated before launch; re-checking components here would only cost time.
        cfg = load_experiment(run_dir / "config.yaml", check_components=False)
        seed_everything(cfg.seed)
        metrics = check_metrics(JOB.get(cfg.job, key="job")(cfg, run_dir))
        write_json(run_dir / "metrics.json", metrics)
        write_json(run_dir / "env.json", {**env, "device": _device(), "ended": now_iso()})
    except BaseException as exc:  # noqa: BLE001 - everything a job raises is the run's failure
        text = traceback.format_exc()
        print(text, file=sys.stderr, flush=True)
        store.mark_finished(run_dir, "failed", error=f"{type(exc).__name__}: {exc}", traceback=text)
        return 1
    store.mark_finished(run_dir, "done")
    print(f"--- gfexp.runner {run_dir.name} done {now_iso()}", flush=True)
    return 0


def _check_folder(store: Store, run_dir: Path) -> None:
    """Before an attempt: the config must still stand for the run id (an edited config.yaml would
    put its results under another config's row), and a killed attempt's temporary files go."""
    problem = store.config_problem(run_dir.name) if _is_run_id(run_dir.name) else None
    if problem is not None:
        raise UserError(f"{problem}; {REPAIR_HINT}", file=str(run_dir / "config.yaml"))
    for path in stale_temps(run_dir):
        path.unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m gfexp.runner RUN_DIR", file=sys.stderr)
        return 2
    keep_freed_memory()
    return execute(Path(argv[0]))


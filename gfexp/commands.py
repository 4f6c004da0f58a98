"""`gfexp run SWEEP.yaml`: expand, validate every run, freeze the list, run what is not done.

    gfexp run sweeps/smoke.yaml --dry-run      # every run with its id, state and overrides
    gfexp run sweeps/smoke.yaml --jobs 2       # skips done runs, retries failed ones
    gfexp run sweeps/table4.yaml --engine ray
    gfexp run sweeps/smoke.yaml train.epochs=2 # key=value overrides on every run (gfexp.overrides)

After training, each finished run is evaluated once more per level of the sweep's `evals:` axes
that is not recorded yet (`runs/<id>/eval/<key>/`, gfexp.eval.records), in this process.

Exit status: 0 when every run and evaluation is done, 1 when one failed, 2 on bad input (nothing
started).
"""

from __future__ import annotations

import argparse
import math
import sys

from gfexp.errors import UserError
from gfexp.overrides import add_argument as add_override_argument
from gfexp.registry import ENGINE
from gfexp.store import Store
from gfexp.sweep import CODE_VERSION, MAX_RUNS, Sweep, level_label, load_sweep


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", help="sweep YAML file")
    add_override_argument(parser, what="every run of the sweep")
    parser.add_argument("--dry-run", action="store_true", help="list the runs; start nothing")
    parser.add_argument("--jobs", type=int, help="runs at once (default: the sweep's engine.jobs)")
    parser.add_argument("--engine", help="ENGINE registry name (default: the sweep's, else local)")
    parser.add_argument("--store", help="store root (default: the sweep's store, results/runs)")
    parser.add_argument("--timeout-s", type=float, help="per-run time limit in seconds (> 0)")
    parser.add_argument("--max-runs", type=int, default=MAX_RUNS,
                        help=f"refuse a sweep that expands to more runs (default {MAX_RUNS})")
    parser.add_argument("--no-table", action="store_true", help="do not render the table at the end")


def build_engine(sweep: Sweep, args: argparse.Namespace):
    spec = sweep.spec.engine
    name = args.engine or spec.name
    jobs = args.jobs if args.jobs is not None else spec.jobs
    if jobs < 1:
        raise UserError("must be at least 1", key="--jobs", value=jobs)
    engine_cls = ENGINE.get(name, key="--engine" if args.engine else "engine.name", file=sweep.file)
    if args.timeout_s is not None and not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        raise UserError("must be a number of seconds greater than 0", key="--timeout-s",
                        value=args.timeout_s)
    timeout = args.timeout_s if args.timeout_s is not None else spec.timeout_s
    return engine_cls(jobs=jobs, timeout_s=timeout, resources=sweep.spec.resources,
                      address=spec.address)


def freeze(sweep: Sweep, store: Store) -> None:
    """Create every run's directory (config + pending status) and the sweep's frozen run list,
    once every existing run's config is known to still stand for its id (else nothing is written)."""
    for run in sweep.runs:
        if store.run_dir(run.id).is_dir():
            store.refuse_edited(run.id)
    for run in sweep.runs:
        store.prepare(run.id, run.config)
    store.freeze(sweep.name, {
        "sweep": sweep.name, "file": sweep.file, "code_version": CODE_VERSION,
        "axes": sweep.axes, "overrides": sweep.overrides, "evals": sweep.spec.evals,
        "runs": [{"id": r.id, "axes": r.axes, "overrides": r.overrides} for r in sweep.runs],
    })


def print_plan(sweep: Sweep, store: Store) -> None:
    states = {r.id: store.state(r.id) if store.run_dir(r.id).is_dir() else "new" for r in sweep.runs}
    print(f"sweep {sweep.name}: {len(sweep.runs)} runs, store {store.root}")
    for run in sweep.runs:
        over = " ".join(f"{k}={level_label(v)}" for k, v in run.overrides.items())
        print(f"  {run.id}  {states[run.id]:<8} {over}")
    counts = {s: list(states.values()).count(s) for s in dict.fromkeys(states.values())}
    print("  " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    for axis in sweep.spec.evals:
        print(f"  evaluated under evals axis {axis}: {', '.join(sweep.axes[axis])}")


def main(args: argparse.Namespace) -> int:
    if args.max_runs < 1:
        raise UserError("must be at least 1", key="--max-runs", value=args.max_runs)
    # every run validated, the command line's overrides applied: nothing started
    sweep = load_sweep(args.sweep, max_runs=args.max_runs, overrides=args.overrides)
    store = Store(args.store or sweep.spec.store)
    store.check_root(key="--store" if args.store else "store", file=None if args.store else sweep.file)
    engine = build_engine(sweep, args)
    if args.dry_run:
        print_plan(sweep, store)
        return 0
    freeze(sweep, store)
    results = engine.execute(sweep.runs, store)  # Ctrl-C / SIGTERM: runs stopped, KeyboardInterrupt
    try:
        store.rebuild_index()
    except OSError as exc:  # disk full: the index is a cache, the run folders are the truth
        print(f"warning: the store's index could not be rebuilt ({exc}); the run folders are intact",
              file=sys.stderr)
    failed = [r for r in results if r.state == "failed"]
    for r in failed:
        print(f"failed {r.run_id}: {r.error}", file=sys.stderr)
    eval_errors = _evaluate(sweep, store)
    for line in eval_errors:
        print(line, file=sys.stderr)
    done = sum(r.state in ("done", "skipped") for r in results)
    print(f"sweep {sweep.name}: {done}/{len(results)} done, {len(failed)} failed; store {store.root}")
    if sweep.spec.table is not None and not args.no_table:
        from gfexp.report.table import render_sweep

        print(render_sweep(sweep, store, "md"))
    return 1 if failed or eval_errors else 0


def _evaluate(sweep: Sweep, store: Store) -> list[str]:
    """What the table shows that is not recorded yet: evaluations under today's definition (the
    `evals:` axes' levels, runs evaluated by an older scorer) and the inference cost of runs trained
    without it (torch is imported only when there are)."""
    from gfexp.eval.records import missing_costs, stale_evaluations

    if not stale_evaluations(sweep, store) and not missing_costs(sweep, store):
        return []
    from gfexp.eval.commands import evaluate_sweep, record_costs

    return evaluate_sweep(sweep, store) + record_costs(sweep, store)

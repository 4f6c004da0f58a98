"""`gfexp report SWEEP.yaml -o DIR`: one page of a sweep's results, Markdown and HTML.

    gfexp report sweeps/smoke.yaml -o results/report/smoke
    gfexp report sweeps/smoke.yaml -o out --run <run id> --worst 3

Writes `DIR/report.md` with its figures in `DIR/figures/*.png`, and `DIR/report.html`, the same
page as one file (figures embedded). The page: the table, training curves, EPDMS against latency
and parameters (Pareto front), sub-metric bars, the worst test scenes per sub-metric of one run
(`--run`, default the best row's first seed) and the Gaussians after every encoder block of a
gaussian-backend run (gfexp/report/page.py). Nothing is trained; planning the failure scenes and
the Gaussians' scene again takes a checkpoint load and one forward each. This module imports
nothing heavy, so `--help` answers at once.
"""

from __future__ import annotations

import argparse

from gfexp.overrides import add_argument as add_override_argument
from gfexp.sweep import MAX_RUNS

DEFAULT_WORST = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", help="sweep YAML file")
    parser.add_argument("-o", "--out", required=True, metavar="DIR",
                        help="folder for report.md, report.html and figures/ (made if missing)")
    parser.add_argument("--run", default=None, metavar="ID",
                        help="run id whose worst scenes are drawn (default: the best row's first seed)")
    parser.add_argument("--worst", type=int, default=DEFAULT_WORST,
                        help=f"scenes per sub-metric in failure mining (default {DEFAULT_WORST})")
    parser.add_argument("--store", help="store root (default: the sweep's store, results/runs)")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if available)")
    parser.add_argument("--max-runs", type=int, default=MAX_RUNS,
                        help=f"refuse a sweep that expands to more runs (default {MAX_RUNS})")
    add_override_argument(parser, what="every run, as the sweep was run (`gfexp run SWEEP KEY=VALUE ...`)")


def main(args: argparse.Namespace) -> int:
    from gfexp.report.page import build_report, check_out, write_report
    from gfexp.store import Store
    from gfexp.sweep import load_sweep

    check_out(args.out)
    sweep = load_sweep(args.sweep, check_components=False, max_runs=args.max_runs, overrides=args.overrides)
    store = Store(args.store or sweep.spec.store)
    report = build_report(sweep, store, run=args.run, worst=args.worst, device=args.device)
    paths = write_report(report, args.out)
    for line in report.skipped:
        print(f"report: left out {line}")
    print(f"wrote {paths[0]} and {paths[1]} ({len(paths) - 2} figure(s))")
    return 0

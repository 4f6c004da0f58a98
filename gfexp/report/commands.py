"""`gfexp table SWEEP.yaml --format md|latex|csv`: the sweep's table, from the store alone.

    gfexp table sweeps/smoke.yaml                       # markdown on stdout
    gfexp table sweeps/table4.yaml --format latex --out results/table4.tex
    gfexp table sweeps/table6_fusion.yaml data.source=navsim "data.navsim={...}"   # as it was run

`KEY=VALUE` items are the ones the sweep was run with (`gfexp run SWEEP KEY=VALUE ...`): they are
part of every run's id. Nothing runs: the sweep is expanded only to find its run ids (component names are not checked, so
a store copied from a cluster renders without the cluster's plugins installed). A damaged run
(gfexp.store.Store.problems) is left out of its cell and listed, on stderr too.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gfexp.io import write_atomic
from gfexp.overrides import add_argument as add_override_argument
from gfexp.report.table import FORMATS, build_table, damage_lines, render
from gfexp.store import Store
from gfexp.sweep import MAX_RUNS, load_sweep


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", help="sweep YAML file")
    parser.add_argument("--format", default="md", choices=FORMATS, help="output format (default md)")
    parser.add_argument("--store", help="store root (default: the sweep's store, results/runs)")
    parser.add_argument("--out", help="write to this file instead of stdout")
    parser.add_argument("--max-runs", type=int, default=MAX_RUNS,
                        help=f"refuse a sweep that expands to more runs (default {MAX_RUNS})")
    add_override_argument(parser, what="every run, as the sweep was run")


def main(args: argparse.Namespace) -> int:
    sweep = load_sweep(args.sweep, check_components=False, max_runs=args.max_runs, overrides=args.overrides)
    store = Store(args.store or sweep.spec.store)
    table = build_table(sweep, store)
    text = render(table, args.format)
    for line in damage_lines(table):  # said on stderr too: a LaTeX or CSV table has no notes
        print(f"gfexp table: {line}", file=sys.stderr)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(Path(args.out), text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0

"""`gfexp compare SWEEP ROW_A ROW_B`: is row A better than row B, by a paired bootstrap?

    gfexp compare sweeps/table4_ablation.yaml gaussian_full transfuser
    gfexp compare sweeps/smoke.yaml variant=gaussian variant=flatten --group cascade --metric pdms --json

Prints A minus B on `--metric` with its 95 % interval and p-value, each row's seeds (used of
expected, and which runs are not finished), scenes, mean and seed std, then the same difference for
every score column of scenes.csv (sub-metrics, PDMS, EPDMS). Scores are as scenes.csv holds them
(fractions, not the table's `scale`). Rows are the table's row labels or their axis=level form;
with column axes, `--group` picks one column group (default: each in turn). Same seed and
replicates as `gfexp table` (defaults), so the numbers are the table's Δ numbers.
"""

from __future__ import annotations

import argparse
import json

from gfexp.errors import UserError
from gfexp.overrides import add_argument as add_override_argument
from gfexp.report.significance import (LEVEL, REPLICATES, SEED, Bootstrap, RowScores, compare_rows,
                                       row_scores, score_columns)
from gfexp.store import Store
from gfexp.sweep import MAX_RUNS, axes_label, load_sweep, table_axes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", help="sweep YAML file")
    parser.add_argument("row_a", metavar="ROW_A", help="row label (as the table prints it) or axis=level")
    parser.add_argument("row_b", metavar="ROW_B", help="the row it is compared with")
    parser.add_argument("--metric", default="epdms", help="headline score column (default epdms)")
    parser.add_argument("--group", help="column group, where the table has column axes (default: each)")
    parser.add_argument("--store", help="store root (default: the sweep's store, results/runs)")
    parser.add_argument("--replicates", type=int, default=REPLICATES,
                        help=f"bootstrap replicates (default {REPLICATES})")
    parser.add_argument("--seed", type=int, default=SEED, help=f"bootstrap seed (default {SEED})")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")
    parser.add_argument("--max-runs", type=int, default=MAX_RUNS,
                        help=f"refuse a sweep that expands to more runs (default {MAX_RUNS})")
    add_override_argument(parser, what="every run, as the sweep was run (`gfexp run SWEEP KEY=VALUE ...`)")


def main(args: argparse.Namespace) -> int:
    if args.replicates < 1:
        raise UserError("needs at least one replicate", key="--replicates", value=args.replicates)
    sweep = load_sweep(args.sweep, check_components=False, max_runs=args.max_runs, overrides=args.overrides)
    store = Store(args.store or sweep.spec.store)
    _, col_axes = table_axes(sweep.spec, sweep.axes)
    groups = [args.group] if args.group is not None else list(
        dict.fromkeys(axes_label(r, col_axes) for r in sweep.evaluated))
    found = []
    for group in groups:
        a = row_scores(sweep, store, args.row_a, group)
        b = row_scores(sweep, store, args.row_b, group)
        results = compare_rows(a, b, replicates=args.replicates, seed=args.seed)
        if args.metric not in results:
            raise UserError("not a score column of both rows' scenes.csv", key="--metric",
                            value=args.metric, allowed=score_columns(a, b))
        found.append((a, b, results))
    if args.json:
        print(json.dumps(_as_json(sweep.name, args, found), indent=1))
    else:
        print("\n\n".join(_text(a, b, results, args.metric) for a, b, results in found))
    return 0


def _text(a: RowScores, b: RowScores, results: dict[str, Bootstrap], metric: str) -> str:
    head = results[metric]
    verdict = "significant" if head.significant else "not significant"
    group = f" [{a.group}]" if a.group else ""
    lines = [f"{a.label} - {b.label}{group}, {metric}: {_interval(head)}, p = {head.p:.3f}: {verdict}",
             f"paired bootstrap over {head.n_scenes} test scenes and the seeds, "
             f"{head.replicates} replicates, seed {head.seed}, {round(100 * head.level)} % interval", ""]
    rows = [("row", "seeds", "scenes", f"mean {metric}", "seed std", "not finished"),
            _row_line(a, head.mean_a, head.std_a), _row_line(b, head.mean_b, head.std_b)]
    lines += _columns(rows) + [""]
    subs = [("metric", "diff", f"{round(100 * head.level)} % interval", "p", "")]
    subs += [(m, f"{r.diff:+.4f}", f"[{r.low:+.4f}, {r.high:+.4f}]", f"{r.p:.3f}",
              "*" if r.significant else "") for m, r in results.items()]
    return "\n".join(lines + _columns(subs) + ["* interval excludes 0"])


def _interval(b: Bootstrap) -> str:
    return f"{b.diff:+.4f} [{b.low:+.4f}, {b.high:+.4f}]"


def _row_line(row: RowScores, mean: float, std: float | None) -> tuple[str, ...]:
    expected = row.n_seeds + len(row.skipped)
    return (row.label, f"{row.n_seeds}/{expected}", str(len(row.tokens)), f"{mean:.4f}",
            "" if std is None else f"{std:.4f}", ", ".join(row.skipped))


def _columns(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


def _as_json(name: str, args: argparse.Namespace, found) -> dict:
    def row(r: RowScores, mean: float, std: float | None) -> dict:
        return {"row": r.label, "runs": r.runs, "skipped": r.skipped, "n_seeds": r.n_seeds,
                "n_scenes": len(r.tokens), "mean": mean, "seed_std": std}

    out = []
    for a, b, results in found:
        head = results[args.metric]
        out.append({"group": a.group, "a": row(a, head.mean_a, head.std_a),
                    "b": row(b, head.mean_b, head.std_b),
                    "metrics": {m: {"diff": r.diff, "low": r.low, "high": r.high, "p": r.p,
                                    "significant": r.significant} for m, r in results.items()}})
    return {"sweep": name, "metric": args.metric, "replicates": args.replicates, "seed": args.seed,
            "level": LEVEL, "comparisons": out}

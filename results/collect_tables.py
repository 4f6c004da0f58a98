"""Render every paper table at the small scale from the run store alone: nothing trains or reruns.

    gfexp run sweeps/small/table4_ablation.yaml     # the runs (resumable: done runs are skipped)
    python results/collect_tables.py                # results/small/*, results/README.md's agreement
    python results/collect_tables.py --store DIR --out DIR --readme FILE SWEEP.yaml ...

For each sweep (default: every sweeps/small/*.yaml), named after its file's stem:
- every run done: `<out>/<table>.md` and `<table>.tex`: the table (gfexp table's md / LaTeX), the
  command that ran it, the machine(s), the wall time in all and per run, and the runs' commit(s);
- otherwise: `<out>/<table>.partial.md` only, headed INCOMPLETE (n done / n total) with the table so
  far and the runs not done, and any final `.md` / `.tex` left from before is removed (it is no
  longer this sweep's table). A complete table removes its stale `.partial.md`.
`<out>/README.md` lists every table's status. The "Agreement with the paper" section of `--readme`
(between AGREEMENT_BEGIN and AGREEMENT_END; appended when absent) is rewritten table by table from
the paired bootstrap (gfexp/report/agreement.py): which of the paper's orderings hold, which are
reversed, which differences are inside the noise; incomplete tables are listed as pending.
The output depends only on the store and the commit it is rendered at, so a rerun rewrites the
same bytes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # render with this checkout's gfexp, whatever an installed copy is
    sys.path.insert(0, str(ROOT))
SMALL = ROOT / "sweeps" / "small"
# The paper's order; other sweeps/small files follow, by name
ORDER = ("table1_pdms", "table2_epdms", "table3_closed_loop", "table4_ablation", "table6_fusion",
         "appendix_c_gaussians", "appendix_c_blocks", "appendix_c_stages", "postproc_smooth")
AGREEMENT_BEGIN = "<!-- agreement: written by results/collect_tables.py; edits between the markers are lost -->"
AGREEMENT_END = "<!-- /agreement -->"


@dataclass
class RunInfo:
    id: str
    row: str
    seed: str
    state: str
    wall_s: float | None = None
    commit: str | None = None
    machine: str | None = None
    error: str | None = None
    cost_measured: str | None = None  # commit and machine of its cost record (gfexp.eval.cost), if any


@dataclass
class TableRuns:
    name: str  # the table's file name: the sweep file's stem
    path: str  # the sweep file as the command names it
    sweep: object  # gfexp.sweep.Sweep
    store: object = None  # gfexp.store.Store
    runs: list[RunInfo] = field(default_factory=list)

    @property
    def done(self) -> int:
        return sum(r.state == "done" for r in self.runs)

    @property
    def complete(self) -> bool:
        return self.done == len(self.runs)


# ---- reading the store -------------------------------------------------------------------------


def shown_path(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if ROOT in path.parents else str(path)


def head_commit() -> str:
    """HEAD's short hash, marked when tracked files differ from it (the code that rendered is then not HEAD)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    # rendered pages under results/ are this script's output, not code that renders them
    code = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results/**/*.md",
               ":(exclude)results/*.md", ":(exclude)results/**/*.tex", ":(exclude)results/learning/*")
    return commit + (" (with uncommitted changes)" if code else "")


def read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def machine(env: dict) -> str | None:
    if not env:
        return None
    threads = env.get("omp_num_threads") or "?"
    return (f"{env.get('platform', '?')}, {env.get('cpu_count', '?')} cores, {env.get('device', '?')}, "
            f"{threads} thread(s) per run")


def load_table(path: Path, store_root: Path | None) -> TableRuns:
    from gfexp.eval.records import evaluation_dir, is_cost_figure, missing_costs
    from gfexp.store import Store
    from gfexp.sweep import axes_label, load_sweep, table_axes

    sweep = load_sweep(path, check_components=False)
    store = Store(store_root or ROOT / sweep.spec.store)  # the sweep's store, from the repo root
    rows, cols = table_axes(sweep.spec, sweep.axes)
    table = TableRuns(path.stem, shown_path(path), sweep, store)
    unmeasured = {run.id for run in missing_costs(sweep, store)}
    shows_cost = sweep.spec.table is not None and any(is_cost_figure(e) for e in sweep.spec.table.extras)
    for run in sweep.evaluated:  # each (run, evaluation) a row shows; `evals:` axes show a run twice
        d = store.run_dir(run.id)
        status, env = read(d / "status.json"), read(d / "env.json")
        label = " / ".join(p for p in (axes_label(run, rows), axes_label(run, cols)) if p)
        state = status.get("state", "not started")
        if state == "done" and evaluation_dir(store, run) is None:
            state = "trained, evaluation not recorded"  # `gfexp run` records it
        elif state == "done" and run.id in unmeasured:
            state = "trained, inference cost not measured"  # `gfexp run` measures it
        table.runs.append(RunInfo(run.id, label, run.axes["seed"], state,
                                  status.get("duration_s"), (env.get("git_commit") or "")[:7] or None,
                                  machine(env), status.get("error"),
                                  cost_measured(store, run) if shows_cost else None))
    return table


def cost_measured(store, run) -> str | None:
    """Where a run's cost record (measured after training, `gfexp run`) was timed: commit, machine."""
    from gfexp.eval.records import DEFINITION_JSON, cost_record_dir

    where = cost_record_dir(store, run)
    env = read(where / DEFINITION_JSON).get("measured_on", {}) if where is not None else {}
    if not env:
        return None
    return f"commit {(env.get('git_commit') or 'unknown')[:7]}, {env.get('platform', '?')}, {env.get('cpu_count', '?')} cores"


# ---- rendering ---------------------------------------------------------------------------------


def hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h"


def provenance(t: TableRuns, commit: str) -> list[str]:
    """Command, machine(s), wall time (in all and per run) and commit(s) of the runs, in words."""
    done = list({r.id: r for r in t.runs if r.state == "done"}.values())  # a run once, however often shown
    walls = [r.wall_s for r in done if r.wall_s is not None]
    commits = _counted(r.commit or "unknown" for r in done)
    machines = _counted(r.machine or "unknown" for r in done)
    runs = f"{len(walls)} run{'' if len(walls) == 1 else 's'}"
    return [f"Runs: `gfexp run {t.path}` (store `{shown_path(t.store.root)}`); this page: "
            f"`python results/collect_tables.py`, from the store alone, at commit {commit}.",
            f"Commit(s) of the runs: {commits or '-'}.",
            f"Machine(s): {machines or '-'}.",
            f"Wall time: {hours(sum(walls))} in all over {runs} (each run's last attempt; data generation "
            "is cached across runs); per run below.",
            *([f"Inference cost (FLOPs, MACs, latency) measured after training by `gfexp run` "
               f"(gfexp.eval.cost): {costs}."] if (costs := _counted(r.cost_measured for r in done if r.cost_measured)) else [])]


def _counted(values) -> str:
    counts: dict[str, int] = {}
    for v in values:
        counts[v] = counts.get(v, 0) + 1
    return "; ".join(f"{v} ({n} run{'s' if n > 1 else ''})" for v, n in sorted(counts.items()))


def run_list(t: TableRuns) -> list[str]:
    lines = ["| run | row | seed | state | wall | commit |", "| --- | --- | --: | --- | --: | --- |"]
    for r in t.runs:
        wall = "" if r.wall_s is None else f"{r.wall_s / 60:.1f} min"
        state = r.state if not r.error else f"{r.state}: {r.error}"
        lines.append(f"| `{r.id}` | {r.row} | {r.seed} | {state.replace('|', '/')} | {wall} | {r.commit or ''} |")
    return lines


def final_md(t: TableRuns, commit: str) -> str:
    from gfexp.report.table import render_sweep

    body = render_sweep(t.sweep, t.store, "md")
    return "\n".join([f"# {t.name} (small scale)", "", *provenance(t, commit), "", body.rstrip(), "",
                      "## Runs", "", *run_list(t), ""])


def final_tex(t: TableRuns, commit: str) -> str:
    from gfexp.report.table import render_sweep

    head = [f"% {line}" for line in provenance(t, commit)]
    return "\n".join([f"% {t.name} (small scale), rendered by results/collect_tables.py", *head,
                      render_sweep(t.sweep, t.store, "latex").rstrip(), ""])


def partial_md(t: TableRuns, commit: str) -> str:
    from gfexp.report.table import render_sweep

    waiting = [r for r in t.runs if r.state != "done"]
    return "\n".join([f"# {t.name} (small scale): INCOMPLETE, {t.done}/{len(t.runs)} runs done", "",
                      "Not a result: a table is final only once every run is done. Resume with "
                      f"`gfexp run {t.path}` (done runs are skipped), then rerun this script.", "",
                      *provenance(t, commit), "", "The table so far:", "",
                      render_sweep(t.sweep, t.store, "md").rstrip(), "",
                      f"## Runs not done ({len(waiting)})", "",
                      *run_list(TableRuns(t.name, t.path, t.sweep, t.store, waiting)), ""])


def write_table(t: TableRuns, out: Path, commit: str) -> list[Path]:
    """The table's files, final or partial; the other kind, left from an earlier state, removed."""
    final, partial = [out / f"{t.name}.md", out / f"{t.name}.tex"], [out / f"{t.name}.partial.md"]
    if t.complete:
        texts, stale = [final_md(t, commit), final_tex(t, commit)], partial
        written = final
    else:
        texts, stale, written = [partial_md(t, commit)], final, partial
    for path, text in zip(written, texts):
        path.write_text(text)
    for path in stale:
        path.unlink(missing_ok=True)
    return written


def index_md(tables: list[TableRuns], commit: str) -> str:
    lines = ["# Paper tables at the small scale", "",
             f"Written by `python results/collect_tables.py` at commit {commit} from the store alone. A table "
             "is final (`<table>.md`, `<table>.tex`) once every run is done; until then only "
             "`<table>.partial.md` exists. Wall time: the sum over the table's done runs, each counted "
             "once however many of its evaluations the table shows, each run on one core; the small "
             "scale's engine runs two at once on the 2-core machine, so a table alone takes about half "
             "of it there (the budget of issue 9: 4 hours of that machine per table).", "",
             "| table | sweep | status | runs done | wall time of done runs | file |",
             "| --- | --- | --- | --: | --: | --- |"]
    for t in tables:
        wall = sum({r.id: r.wall_s or 0.0 for r in t.runs if r.state == "done"}.values())
        status, file = ("complete", f"{t.name}.md") if t.complete else ("incomplete", f"{t.name}.partial.md")
        lines.append(f"| {t.name} | `{t.path}` | {status} | {t.done}/{len(t.runs)} | {hours(wall)} | "
                     f"[{file}]({file}) |")
    return "\n".join(lines) + "\n"


# ---- agreement with the paper ------------------------------------------------------------------


def agreement(t: TableRuns) -> list[str]:
    """One table's lines: the paper's orderings against ours, or its reference deltas (no paper)."""
    from gfexp.report.agreement import headline, orderings

    head = f"### {t.name}"
    if not t.complete:
        return [head, "", f"Pending: {t.done}/{len(t.runs)} runs done; nothing is claimed until every run is.", ""]
    found = orderings(t.sweep, t.store)
    if not found:
        return [head, "", *own_deltas(t, headline(t.sweep)), ""]
    return [head, "", summary(found), "", "| pair (paper's order) | paper | ours, 95 % interval | verdict |",
            "| --- | --: | --: | --- |", *[ordering_line(o) for o in found], ""]


def summary(found) -> str:
    tested = [o for o in found if o.ours is not None]
    holds = sum(o.verdict == "holds" for o in tested)
    reversed_ = sum(o.verdict == "reversed" for o in tested)
    noise = len(tested) - holds - reversed_
    metric = found[0].metric.upper()
    return (f"{metric}, {len(found)} pairs of rows with the paper's numbers. The paper's ordering holds: "
            f"{holds}; reversed: {reversed_}; inside the noise (95 % interval holds 0): {noise}"
            + (f"; not tested: {len(found) - len(tested)}" if len(tested) < len(found) else "") + ".")


def ordering_line(o) -> str:
    group = f" [{o.group}]" if o.group else ""
    sign = "=" if o.paper_tie else (">" if o.goal == "max" else "<")
    paper = f"{o.paper_a - o.paper_b:+.1f}"
    ours = "–" if o.ours is None else f"{o.ours.diff:+.1f} [{o.ours.low:+.1f}, {o.ours.high:+.1f}]"
    return f"| {o.a} {sign} {o.b}{group} | {paper} | {ours} | {o.verdict} |"


def own_deltas(t: TableRuns, metric: str) -> list[str]:
    """A table the paper does not have: each row against the sweep's reference row."""
    from gfexp.report.table import build_table

    table = build_table(t.sweep, t.store)
    if table.reference is None:
        return ["Not in the paper, and no `table.reference` row to compare the others with."]
    lines = [f"Not in the paper: {metric.upper()} of each row against `{table.reference}` (paired bootstrap)."]
    for (row, group, m), b in sorted(table.deltas.items()):
        if m != metric:
            continue
        verdict = "significant" if b.significant else "inside the noise"
        lines.append(f"- {row}{f' [{group}]' if group else ''}: {b.diff:+.1f} [{b.low:+.1f}, {b.high:+.1f}], {verdict}")
    return lines


def agreement_section(tables: list[TableRuns], commit: str) -> str:
    lines = [AGREEMENT_BEGIN, "## Agreement with the paper", "",
             f"Small-scale tables against the paper's numbers, rendered at commit {commit} by "
             "`python results/collect_tables.py` from the store: for every two rows the paper gives a "
             "number, does our paired bootstrap (test scenes and seeds, 95 %) put them in the paper's order?", ""]
    for t in tables:
        lines += agreement(t)
    return "\n".join(lines + [AGREEMENT_END])


def update_readme(path: Path, section: str) -> None:
    """Replace the text between the markers (kept by results/collect.py), or append it."""
    text = path.read_text() if path.is_file() else ""
    if AGREEMENT_BEGIN in text and AGREEMENT_END in text:
        before, rest = text.split(AGREEMENT_BEGIN, 1)
        after = rest.split(AGREEMENT_END, 1)[1]
        text = before + section + after
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + section + "\n"
    path.write_text(text)


# ---- main --------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweeps", nargs="*", type=Path, help="sweep files (default: sweeps/small/*.yaml)")
    parser.add_argument("--store", type=Path, help="store root (default: each sweep's, results/runs)")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "small", help="where the tables go")
    parser.add_argument("--readme", type=Path, default=ROOT / "results" / "README.md",
                        help="the file whose 'Agreement with the paper' section is rewritten")
    args = parser.parse_args(argv)
    from gfexp.errors import UserError

    paths = args.sweeps or sorted(SMALL.glob("*.yaml"), key=lambda p: (ORDER.index(p.stem) if p.stem in ORDER
                                                                     else len(ORDER), p.stem))
    try:
        tables = [load_table(p, args.store) for p in paths]
    except UserError as exc:
        print(f"collect_tables: error: {exc}", file=sys.stderr)
        return 2
    commit = head_commit()
    args.out.mkdir(parents=True, exist_ok=True)
    for t in tables:
        written = write_table(t, args.out, commit)
        print(f"{t.name}: {t.done}/{len(t.runs)} runs done -> {', '.join(shown_path(p) for p in written)}")
    (args.out / "README.md").write_text(index_md(tables, commit))
    update_readme(args.readme, agreement_section(tables, commit))
    return 0


if __name__ == "__main__":
    sys.exit(main())

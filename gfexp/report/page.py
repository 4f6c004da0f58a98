"""`gfexp report`'s page: a sweep's tables and figures, from its store, as Markdown + HTML.

    report = build_report(sweep, store, run=None, worst=2)   # sections, figures (matplotlib)
    write_report(report, "results/report/smoke")             # report.md, figures/*.png, report.html

Sections, in order: the table (`gfexp table`'s Markdown), training curves of every trained run
(`scalars.csv`, else `train_log.jsonl`: epoch mean and validation total loss, one panel per
config with its seeds overlaid), EPDMS against latency and against parameters with the Pareto
front, the sub-metric means of every row, failure mining (the worst test scenes per sub-metric of
one run, drawn from their scene records with the run's plan and the expert: paper Figure 6), and
the Gaussians after every encoder block over the BEV target (paper Figure 3). Figures read the
same cells as the table (`table.collect`), so a bar and a table cell never disagree. A piece that
cannot be drawn (a run not done, no latency recorded, no Gaussian run) is left out with a line
saying why; only bad flags raise.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from matplotlib.figure import Figure

from gfexp.errors import UserError
from gfexp.eval import records
from gfexp.report import figures as F
from gfexp.report.labels import metric_label
from gfexp.report.table import LOAD_MARK, OUR_DEVICE, build_table, collect, render
from gfexp.store import Store
from gfexp.sweep import Run, Sweep, axes_label, table_axes
from gfexp.tracking import read_epoch_curves

FIGURES_DIR = "figures"
MARKDOWN, HTML = "report.md", "report.html"
COSTS = ("latency_ms", "params_m")
MAX_WORST = 8  # scenes per sub-metric: a row of the failure figure
FIGURE_NAMES = ("curves", "cost", "submetrics", "failures", "gaussians")  # the files a page may have


@dataclass
class Report:
    title: str
    lines: list[str] = field(default_factory=list)  # the Markdown, figures as ![...](figures/x.png)
    figures: dict[str, Figure] = field(default_factory=dict)  # file name (no suffix) -> figure
    skipped: list[str] = field(default_factory=list)  # every "left out: why" line

    def heading(self, text: str) -> None:
        self.lines += [f"## {text}", ""]

    def text(self, text: str) -> None:
        self.lines += [text, ""]

    def skip(self, what: str, why: str) -> None:
        self.skipped.append(f"{what}: {why}")
        self.text(f"*Left out: {what}: {why}.*")

    def figure(self, name: str, fig: Figure, caption: str) -> None:
        assert name in FIGURE_NAMES, name  # write_report clears the stale ones by these names
        self.figures[name] = fig
        self.text(f"![{caption}]({FIGURES_DIR}/{name}.png)")


def build_report(sweep: Sweep, store: Store, *, run: str | None = None, worst: int = 2,
                 device: str | None = None, log: Callable[[str], None] = print) -> Report:
    """Every section of the page. `run`: the run id failure mining draws (default: the best row's
    first seed with a checkpoint); `worst`: scenes per sub-metric. Raises UserError for bad flags."""
    if not 1 <= worst <= MAX_WORST:
        raise UserError("scenes per sub-metric", key="--worst", value=worst, allowed=[f"1..{MAX_WORST}"])
    chosen = _check_run(sweep, store, run)
    report = Report(f"Report: {sweep.name}")
    report.lines += [f"# {report.title}", ""]
    report.text(_summary(sweep, store))
    cells = Cells(sweep, store)
    sections = [("table", lambda: table_section(report, sweep, store)),
                ("training curves", lambda: curves_section(report, sweep, store)),
                ("EPDMS against cost", lambda: cost_section(report, cells)),
                ("sub-metrics", lambda: submetric_section(report, cells))]
    for name, section in sections:
        log(f"report: {name}")
        section()
    from gfexp.report.mining import Models, failure_section, gaussian_section

    models = Models(store, device=device, log=log)
    mined = failure_section(report, store, cells, chosen, worst, models)
    gaussian_section(report, store, cells, mined, models)
    return report


def write_report(report: Report, out: str | Path) -> list[Path]:
    """`out/report.md`, `out/figures/<name>.png` and `out/report.html` (the PNGs embedded)."""
    from gfexp.io import write_atomic
    from gfexp.report.html import to_html

    out = check_out(out)
    (out / FIGURES_DIR).mkdir(parents=True, exist_ok=True)
    images = {}
    for name, fig in report.figures.items():
        rel = f"{FIGURES_DIR}/{name}.png"
        images[rel] = F.png(fig)
        (out / rel).write_bytes(images[rel])
    for name in set(FIGURE_NAMES) - set(report.figures):  # an earlier page's figure, left out now
        (out / FIGURES_DIR / f"{name}.png").unlink(missing_ok=True)
    markdown = "\n".join(report.lines).rstrip() + "\n"
    write_atomic(out / MARKDOWN, markdown)
    write_atomic(out / HTML, to_html(markdown, images, title=report.title))
    return [out / MARKDOWN, out / HTML, *(out / rel for rel in images)]


def check_out(out: str | Path) -> Path:
    """The output folder, refused before any work when it is a file."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError("not a folder", key="-o", value=str(out), allowed=["a folder (made if missing)"])
    return out


# ---- runs and cells ----------------------------------------------------------------------------


def _done(store: Store, run: Run) -> bool:
    return store.run_dir(run.id).is_dir() and store.state(run.id) == "done"


def has_checkpoint(store: Store, run: Run) -> bool:
    return _done(store, run) and (store.run_dir(run.id) / "checkpoint.pt").is_file()


def _check_run(sweep: Sweep, store: Store, run: str | None) -> Run | None:
    """The run `--run` names: one of the sweep's, finished, with a checkpoint to plan with."""
    if run is None:
        return None
    ok = [r for r in sweep.runs if has_checkpoint(store, r)]
    found = next((r for r in ok if r.id == run), None)
    if found is None:
        state = next((store.state(r.id) for r in sweep.runs if r.id == run and store.run_dir(r.id).is_dir()), None)
        why = "not a run of this sweep" if all(r.id != run for r in sweep.runs) else \
            f"that run is {state or 'not started'}" if state != "done" else "that run has no checkpoint.pt"
        raise UserError(f"{why}; failure mining needs a finished run with a checkpoint", key="--run",
                        value=run, allowed=[f"{r.id} ({r.label()})" for r in ok] or ["none finished yet"])
    return found


def _summary(sweep: Sweep, store: Store) -> str:
    done = [r for r in sweep.runs if _done(store, r)]
    missing = [f"{r.label()} ({store.state(r.id) if store.run_dir(r.id).is_dir() else 'not started'})"
               for r in sweep.runs if not _done(store, r)]
    text = f"Sweep `{sweep.file or sweep.name}`, store `{store.root}`: {len(done)} of {len(sweep.runs)} runs done."
    return text + (f" Not done: {'; '.join(missing)}." if missing else "")


class Cells:
    """The table's cells for every (row, column group) of the sweep, over what the figures plot:
    EPDMS, the costs and the sub-metrics (fractions, as stored)."""

    def __init__(self, sweep: Sweep, store: Store):
        row_axes, col_axes = table_axes(sweep.spec, sweep.axes)
        names = ["epdms", *COSTS, *F.SUBMETRICS]
        self.cells, rows, groups, _, self.members = collect(sweep, store, row_axes, col_axes, names, {})
        self.keys = [(r, g) for r in rows for g in groups if (r, g) in self.members]

    @staticmethod
    def label(key: tuple[str, str]) -> str:
        return " / ".join(p for p in key if p) or "run"

    def mean(self, key: tuple[str, str], name: str) -> float | None:
        cell = self.cells.get((*key, name))
        return None if cell is None else cell.mean

    def flags(self, key: tuple[str, str], name: str) -> set[str]:
        cell = self.cells.get((*key, name))
        return set() if cell is None else cell.flags


# ---- sections ----------------------------------------------------------------------------------


def table_section(report: Report, sweep: Sweep, store: Store) -> None:
    report.heading("Table")
    try:
        report.text(render(build_table(sweep, store), "md").rstrip())
    except UserError as exc:  # no table: block, no metrics: the figures still stand
        report.skip("the table", str(exc))


def curves_section(report: Report, sweep: Sweep, store: Store) -> None:
    """One panel per trained config (its axes but the seed), each seed's train and val loss."""
    report.heading("Training curves")
    panels: dict[str, list] = {}
    missing = []
    for run in sweep.runs:
        config = axes_label(run, [a for a in run.axes if a != "seed"]) or "run"
        curves = read_epoch_curves(store.run_dir(run.id)) if store.run_dir(run.id).is_dir() else None
        if curves is None:
            missing.append(f"{run.label()} ({_why_no_curves(store, run)})")
            continue
        seed = f"seed {run.axes['seed']}" if "seed" in run.axes else ""
        panels.setdefault(config, []).append((seed, curves))
    if panels:
        report.figure("curves", F.curves_figure(panels),
                      "Total loss per epoch: training mean (solid) and validation (dashed), one colour per seed")
    if missing:
        report.skip("curves of " + "; ".join(missing), "nothing to draw")


def _why_no_curves(store: Store, run: Run) -> str:
    if run.config.get("job") == "baseline_eval":
        return "a baseline planner: nothing is trained"
    if not store.run_dir(run.id).is_dir():
        return "not started"
    state = store.state(run.id)
    return f"{state}, no curve yet" if state != "done" else "no scalars.csv or train_log.jsonl"


def cost_section(report: Report, cells: Cells) -> None:
    """EPDMS (percent) against each cost; rows missing either are named, not plotted."""
    report.heading("EPDMS against cost")
    panels, left = [], []
    for cost in COSTS:
        points, missing = [], []
        for key in cells.keys:
            score, value = cells.mean(key, "epdms"), cells.mean(key, cost)
            if score is None or value is None:
                missing.append(cells.label(key))
                continue
            mark = f" {LOAD_MARK}" if "load" in cells.flags(key, cost) else ""
            points.append(F.Point(cells.label(key) + mark, value, 100 * score))
        name = metric_label(cost, device=OUR_DEVICE).text
        if points:
            panels.append((name, points))
        if missing:
            left.append((f"{name} of {', '.join(missing)}", f"no EPDMS or no {cost} recorded"
                         + (" (`gfexp run` measures it for a table whose extras show it)" if cost == "latency_ms" else "")))
    if panels:
        report.figure("cost", F.cost_figure(panels),
                      "EPDMS against latency and parameters, mean over seeds; red stars: the Pareto front"
                      f" (no other row is both cheaper and better); {LOAD_MARK}: latency measured under load")
    for what, why in left:
        report.skip(what, why)


def submetric_section(report: Report, cells: Cells) -> None:
    report.heading("Sub-metrics")
    rows, left = {}, []
    for key in cells.keys:
        values = {m: (c.mean, c.std) for m in F.SUBMETRICS
                  if (c := cells.cells.get((*key, m))) is not None and c.mean is not None}
        if values:
            rows[cells.label(key)] = values
        else:
            left.append(cells.label(key))
    if rows:
        names = {m: metric_label(m).text for m in F.SUBMETRICS}
        report.figure("submetrics", F.submetric_figure(rows, names),
                      "EPDMS sub-metrics per row: mean over test scenes, then over seeds (error bar: seed std)")
    if left:
        report.skip(f"sub-metrics of {', '.join(left)}", "no finished run")


def read_scene_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def worst_scenes(rows: list[dict], metric: str, n: int) -> list[dict]:
    """The n scenes scoring lowest on `metric`, below a perfect 1 only (a scene at 1 did not fail
    it); ties broken by EPDMS, then token, so the choice is reproducible."""
    failed = [r for r in rows if float(r[metric]) < 1.0]
    return sorted(failed, key=lambda r: (float(r[metric]), float(r["epdms"]), r["token"]))[:n]


def best_run(cells: Cells, store: Store, keys=None) -> tuple[tuple[str, str], Run] | None:
    """The row with the highest mean EPDMS among those with a finished, checkpointed run, and its
    first such seed (sweep order)."""
    ranked = sorted((k for k in (keys or cells.keys) if cells.mean(k, "epdms") is not None),
                    key=lambda k: -cells.mean(k, "epdms"))
    for key in ranked:
        run = next((r for r in cells.members[key] if has_checkpoint(store, r)), None)
        if run is not None:
            return key, run
    return None


def run_scenes(store: Store, run: Run) -> Path | None:
    path = records.scenes_path(store, run)
    return path if path is not None and path.is_file() else None

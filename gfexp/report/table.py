"""A sweep's comparison table, computed from the store alone: mean ± std over seeds, best in bold.

    table = build_table(sweep, store)          # rows/columns from the sweep's axes
    print(render(table, "latex"))              # md | latex (booktabs) | csv (long format)

Rows are the levels of `table.rows` (default: every axis except seeds and columns), column groups
the levels of `table.columns`, each group with every metric; `extras` (parameters, FLOPs, latency)
are means without bold; the paper's numbers (`table.paper`, by row label), metrics and extras
alike, sit beside ours and are never ranked. Headers come from `labels.py` (readable names, ↑ / ↓
where one direction is better, the device of a latency), renamed by `table.labels`.
An axis that is neither a row, a column nor the seed would mix configs in one cell: an error.

A cell is bold only when its row is best on the mean and a paired bootstrap over test scenes and
seeds (`significance.py`, the runs' scenes.csv) says it is better than the runner-up of its
column: a metric without per-scene scores is never bold. With `table.reference` (a row label)
each metric gets a `Δ <metric> vs <reference>` column: the difference and its 95 % interval.
"""

from __future__ import annotations

import csv
import io
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from gfexp.config import read_yaml
from gfexp.errors import UserError
from gfexp.report.labels import Label, axis_label, metric_label, symbol
from gfexp.eval.records import damage, run_metrics
from gfexp.report.significance import Bootstrap, RowScores, compare_rows, load_row
from gfexp.store import Store
from gfexp.sweep import Run, Sweep, axes_label, find_row, table_axes

MISSING = "–"
FORMATS = ("md", "latex", "csv")
# Where our latency_ms is timed: gfexp.eval.cost.inference_cost runs a fresh planner on the CPU, even
# on a GPU machine. Change it here if that changes, or the header says the wrong device.
OUR_DEVICE = "CPU"
LOAD_MARK = "†"
LOAD_NOTE = ("measured under load: other processes kept more than half the cores busy while it was "
             "timed (latency_others_cores in the run's metrics.json)")


@dataclass
class Cell:
    values: list[float]
    # "load": a latency measured under load (marked LOAD_MARK)
    flags: set[str] = field(default_factory=set)

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float | None:
        return statistics.fmean(self.values) if self.values else None

    @property
    def std(self) -> float | None:
        """Sample standard deviation over seeds (None for fewer than two)."""
        return statistics.stdev(self.values) if self.n > 1 else None


@dataclass
class Column:
    group: str  # label of the column-axis levels ('' without column axes)
    metric: str
    kind: str  # metric | delta (vs the reference row) | extra | paper
    goal: str | None = None  # max | min for metrics (bold), None otherwise


@dataclass
class Table:
    row_axes: list[str]
    col_axes: list[str]
    rows: list[str]  # row labels, sweep order
    columns: list[Column]
    cells: dict[tuple[str, str, str], Cell]  # (row, group, metric) -> values over seeds
    paper: dict[str, dict[str, float]]
    expected: dict[str, int]  # row -> runs expected per cell (seeds)
    digits: int = 2
    caption: str | None = None
    best: dict[tuple[str, str], set[str]] = field(default_factory=dict)  # (group, metric) -> rows
    reference: str | None = None  # row label the deltas are against
    deltas: dict[tuple[str, str, str], Bootstrap] = field(default_factory=dict)  # row - reference
    notes: list[str] = field(default_factory=list)  # pairs that could not be compared, and why
    damaged: list[str] = field(default_factory=list)  # runs left out as damaged, and how
    labels: dict[str, str] = field(default_factory=dict)  # table.labels: key -> the sweep's words
    paper_devices: dict[str, str] = field(default_factory=dict)  # metric -> where the paper timed it
    paper_rows: dict[str, str] = field(default_factory=dict)  # our row -> the paper's, where they differ

    def label(self, col: Column) -> Label:
        """The metric's label; a timing names its device: the paper's for its columns, ours else."""
        device = self.paper_devices.get(col.metric) if col.kind == "paper" else OUR_DEVICE
        return metric_label(col.metric, self.labels, device=device)

    def name(self, col: Column, style: str = "unicode", escape=str) -> str:
        """A column's header without its group: 'EPDMS ↑', 'Params (M) (paper)', 'Δ EPDMS vs flatten'.
        `escape` is applied to the words only, so LaTeX's arrows stay math."""
        label = escape(self.label(col).text)
        if col.kind == "delta":
            return f"{symbol('delta', style)} {label} {escape(f'vs {self.reference}')}"
        text = " ".join(p for p in (label, symbol(col.goal or self.label(col).goal, style)) if p)
        return f"{text} (paper)" if col.kind == "paper" else text

    def row_header(self, escape=str) -> str:
        return escape(" / ".join(axis_label(a, self.labels) for a in self.row_axes) or "run")

    def text(self, row: str, col: Column) -> str:
        """A cell as 'mean ± std' (or the plain number for extras and paper columns)."""
        if col.kind == "paper":
            value = self.paper.get(row, {}).get(col.metric)
            return MISSING if value is None else f"{value:.{self.digits}f}"
        if col.kind == "delta":
            return self.delta_text(row, col)
        cell = self.cells.get((row, col.group, col.metric))
        if cell is None or cell.mean is None:
            return MISSING
        mark = f" {LOAD_MARK}" if "load" in cell.flags else ""
        if col.kind == "extra" or cell.n == 1:
            return f"{cell.mean:.{self.digits}f}{mark}"
        return f"{cell.mean:.{self.digits}f} ± {cell.std:.{self.digits}f}{mark}"

    def delta_text(self, row: str, col: Column) -> str:
        """'+diff [low, high]': row minus the reference row, 95 % paired-bootstrap interval."""
        if row == self.reference:
            return "ref"
        b = self.deltas.get((row, col.group, col.metric))
        if b is None:
            return MISSING
        d = self.digits
        return f"{b.diff:+.{d}f} [{b.low:+.{d}f}, {b.high:+.{d}f}]"

    def n_text(self, row: str) -> str:
        ns = [c.n for (r, _, _), c in self.cells.items() if r == row] or [0]
        low, want = min(ns), self.expected.get(row, 0)
        return str(low) if low == want else f"{low}/{want}"


# ---- building ----------------------------------------------------------------------------------


def build_table(sweep: Sweep, store: Store) -> Table:
    spec = sweep.spec.table
    if spec is None:
        raise UserError("this sweep has no `table:` block", file=sweep.file, key="table")
    goals = {m.name: m.goal for m in sweep.spec.metrics}
    metrics = spec.metrics or list(goals)
    if not metrics and not spec.extras:
        raise UserError("no metrics to show: list them in `metrics:`", file=sweep.file, key="metrics")
    row_axes, col_axes = table_axes(sweep.spec, sweep.axes)
    _check_axes(sweep, row_axes, col_axes)
    damaged: list[str] = []
    cells, rows, groups, expected, members = collect(sweep, store, row_axes, col_axes,
                                                      metrics + spec.extras, spec.scale, damaged=damaged)
    paper, devices = _paper_source(spec.paper, sweep.file)
    paper = paper_by_row(paper, rows, spec.paper_rows)
    reference = None if spec.reference is None else find_row(
        spec.reference, sweep.evaluated, row_axes, key="table.reference", file=sweep.file)
    columns = _columns(groups, metrics, spec.extras, goals, reference is not None)
    # the paper's params / FLOPs / latency too, wherever it has them for one of our rows
    columns += [Column("", m, "paper", goals.get(m)) for m in metrics + spec.extras
                if any(m in paper.get(r, {}) for r in rows)]
    table = Table(row_axes, col_axes, rows, columns, cells, paper, expected, spec.digits, spec.caption,
                  reference=reference, labels=dict(spec.labels), paper_devices=devices)
    pairs = _Pairs(store, members, metrics, spec.scale)
    table.best = _best(table, pairs)
    if reference is not None:
        table.deltas = _deltas(table, pairs)
        has = {(g, m) for _, g, m in table.deltas}  # a metric without scenes gets no Δ column
        table.columns = [c for c in columns if c.kind != "delta" or (c.group, c.metric) in has]
    table.notes, table.damaged = pairs.notes, damaged
    table.paper_rows = {r: p for r, p in spec.paper_rows.items() if r in paper and r != p}
    return table


def _columns(groups: list[str], metrics: list[str], extras: list[str], goals: dict[str, str],
             deltas: bool) -> list[Column]:
    """Group-major, so each column group is contiguous (LaTeX \\multicolumn spans); a metric's
    Δ column (with a reference row) follows it."""
    columns = []
    for g in groups:
        for m in metrics:
            columns.append(Column(g, m, "metric", goals.get(m)))
            if deltas:
                columns.append(Column(g, m, "delta"))
        columns += [Column(g, m, "extra") for m in extras]
    return columns


def _check_axes(sweep: Sweep, row_axes: list[str], col_axes: list[str]) -> None:
    for axis, levels in sweep.axes.items():
        if axis != "seed" and axis not in row_axes + col_axes and len(levels) > 1:
            raise UserError(f"axis '{axis}' has {len(levels)} levels but is neither a row nor a "
                            "column: its runs would be averaged together", file=sweep.file,
                            key="table.rows", value=row_axes, allowed=[a for a in sweep.axes if a != "seed"])


def collect(sweep: Sweep, store: Store, row_axes, col_axes, names, scale: dict[str, float], *,
            damaged: list[str] | None = None):
    """Each (row, column group, metric) cell's values over the seeds of finished runs, the row and
    group labels in sweep order, the runs expected per row, and each (row, group)'s runs.
    Also what the report's figures plot, so a figure and the table read the same numbers. A damaged
    run (`gfexp.eval.records.damage`) is left out, and said in `damaged` when a list is given."""
    cells: dict[tuple[str, str, str], Cell] = {}
    rows: dict[str, None] = {}
    groups: dict[str, None] = {}
    expected: dict[str, int] = {}
    members: dict[tuple[str, str], list[Run]] = {}  # (row, group) -> the cell's runs (seeds)
    damaged = [] if damaged is None else damaged
    for run in sweep.evaluated:  # each run once per evaluation (`evals:` axes) it is shown under
        row, group = axes_label(run, row_axes), axes_label(run, col_axes)
        rows[row], groups[group] = None, None
        expected[row] = expected.get(row, 0) + 1
        problems = damage(store, run)
        if problems:  # shown as missing, said below the table: never a number of another config
            damaged.append(f"{run.id} [{run.label()}]: {'; '.join(problems)}")
            continue
        members.setdefault((row, group), []).append(run)
        metrics = run_metrics(store, run)  # {} until the run is done and that evaluation recorded
        for name in names:
            cell = cells.setdefault((row, group, name), Cell([]))
            if name in metrics:
                cell.values.append(float(metrics[name]) * scale.get(name, 1.0))
                cell.flags |= _latency_flags(name, metrics)
    n_groups = max(1, len(groups))
    expected = {r: n // n_groups for r, n in expected.items()}
    for row, group, _ in cells:  # a cell whose every run is damaged has no members
        members.setdefault((row, group), [])
    damaged[:] = list(dict.fromkeys(damaged))
    return cells, list(rows), list(groups), expected, members


def _latency_flags(name: str, metrics: dict) -> set[str]:
    """{"load"} when a run measured this latency under load (gfexp.eval.latency.latency_metrics);
    older runs did not record it. (The header's device is OUR_DEVICE.)"""
    if not name.startswith("latency_ms"):
        return set()
    loaded = metrics.get(f"latency_under_load{name[len('latency_ms'):]}")  # '' (1 thread) or '_nt'
    return {"load"} if loaded else set()


def paper_by_row(paper: dict[str, dict[str, float]], rows: list[str],
                 paper_rows: dict[str, str]) -> dict[str, dict[str, float]]:
    """The paper's numbers keyed by our row labels: row -> the paper's row `paper_rows` names
    (the row's own label where it names none); rows the paper lacks are left out."""
    out = {}
    for row in rows:
        key = paper_rows.get(row, row)
        if key in paper:
            out[row] = paper[key]
    return out


def paper_numbers(source, sweep_file: str | None) -> dict[str, dict[str, float]]:
    """The paper's numbers: row label -> {metric: value}."""
    return _paper_source(source, sweep_file)[0]


def _paper_source(source, sweep_file: str | None) -> tuple[dict[str, dict[str, float]], dict[str, str]]:
    """The paper's numbers and, from the file's top-level `measured_on: {metric: device}`, where
    it timed them (a latency on the paper's GPU is not ours on a CPU)."""
    if source is None:
        return {}, {}
    if isinstance(source, dict):
        return source, {}
    # "file.yaml#section" picks one table of a file holding several (baselines/paper.yaml).
    file, _, section = str(source).partition("#")
    path = Path(file)
    if not path.is_absolute() and sweep_file:
        path = Path(sweep_file).parent / path
    whole = data = read_yaml(path)
    if section:
        if not isinstance(data, dict) or section not in data:
            raise UserError("no such table in the paper numbers", file=str(path), key="table.paper",
                            value=section, allowed=sorted(data) if isinstance(data, dict) else [])
        data = data[section]
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise UserError("paper numbers must map row label -> {metric: value}", file=str(path),
                        key="table.paper")
    devices = whole.get("measured_on", {}) if section else {}
    if not isinstance(devices, dict):
        raise UserError("measured_on must map metric -> device", file=str(path), key="measured_on")
    return data, {str(k): str(v) for k, v in devices.items()}


class _Pairs:
    """The cells' per-scene scores, read once, and their bootstraps, each pair computed once."""

    def __init__(self, store: Store, members: dict[tuple[str, str], list[Run]], metrics: list[str],
                 scale: dict[str, float]):
        self.store, self.members, self.metrics, self.scale = store, members, metrics, scale
        self.rows: dict[tuple[str, str], RowScores | None] = {}
        self.done: dict[tuple[str, str, str], dict[str, Bootstrap]] = {}
        self.notes: list[str] = []

    def row(self, row: str, group: str) -> RowScores | None:
        if (row, group) not in self.rows:
            try:
                self.rows[(row, group)] = load_row(self.store, self.members[(row, group)],
                                                   label=row, group=group)
            except UserError as exc:  # seeds scored different scenes: no significance, say why
                self.rows[(row, group)] = None
                self.notes.append(str(exc))
        return self.rows[(row, group)]

    def compare(self, a: str, b: str, group: str, metric: str) -> Bootstrap | None:
        """Row a minus row b in `group` (in the table's units), None without per-scene scores."""
        if (a, b, group) not in self.done:
            ra, rb = self.row(a, group), self.row(b, group)
            self.done[(a, b, group)] = {}
            if ra is not None and rb is not None and ra.runs and rb.runs:
                try:
                    self.done[(a, b, group)] = compare_rows(ra, rb, self.metrics)
                except UserError as exc:  # the rows scored different scenes: not comparable
                    self.notes.append(str(exc))
        result = self.done[(a, b, group)].get(metric)
        return None if result is None else result.scaled(self.scale.get(metric, 1.0))


def _deltas(table: Table, pairs: _Pairs) -> dict[tuple[str, str, str], Bootstrap]:
    out = {}
    for col in table.columns:
        if col.kind != "delta":
            continue
        for row in table.rows:
            b = None if row == table.reference else pairs.compare(row, table.reference, col.group,
                                                                  col.metric)
            if b is not None:
                out[(row, col.group, col.metric)] = b
    return out


def _best(table: Table, pairs: _Pairs) -> dict[tuple[str, str], set[str]]:
    """(group, metric) -> {row} for the best row on the mean when it is significantly better than
    the runner-up (paired bootstrap in the goal's direction); ties and unscored metrics: none."""
    best = {}
    for col in table.columns:
        if col.kind != "metric" or col.goal is None:
            continue
        means = {r: table.cells[(r, col.group, col.metric)].mean for r in table.rows
                 if (r, col.group, col.metric) in table.cells}
        ranked = sorted(((m, r) for r, m in means.items() if m is not None),
                        key=lambda mr: -mr[0] if col.goal == "max" else mr[0])
        if len(ranked) < 2 or round(ranked[0][0] - ranked[1][0], 12) == 0:
            continue
        (_, first), (_, second) = ranked[:2]
        b = pairs.compare(first, second, col.group, col.metric)
        if b is not None and (b.low > 0 if col.goal == "max" else b.high < 0):
            best[(col.group, col.metric)] = {first}
    return best


# ---- rendering ---------------------------------------------------------------------------------


def render(table: Table, fmt: str) -> str:
    if fmt == "md":
        return _markdown(table)
    if fmt == "latex":
        return _latex(table)
    if fmt == "csv":
        return _csv(table)
    raise UserError("unknown table format", key="--format", value=fmt, allowed=FORMATS)


def render_sweep(sweep: Sweep, store: Store, fmt: str = "md") -> str:
    return render(build_table(sweep, store), fmt)


def _header(t: Table, col: Column) -> str:
    name = t.name(col)
    return f"{col.group} / {name}" if col.group else name


def _is_best(table: Table, row: str, col: Column) -> bool:
    """Only our metric cells are ranked: never deltas, extras or the paper's numbers."""
    return col.kind == "metric" and row in table.best.get((col.group, col.metric), set())


def _notes(t: Table) -> list[str]:
    lines = ["Bold: best mean and better than the runner-up by a paired bootstrap over test scenes "
             "and seeds (95 % interval excludes 0)."]
    if t.reference is not None:
        lines.append(f"Δ vs {t.reference}: mean difference [95 % interval], same bootstrap.")
    if _any_under_load(t):
        lines.append(f"{LOAD_MARK} {LOAD_NOTE}.")
    if t.paper_rows:
        pairs = ", ".join(f"{ours} beside the paper's {theirs}" for ours, theirs in t.paper_rows.items())
        lines.append(f"Paper columns: {pairs}.")
    lines += [f"Not compared: {n}" for n in dict.fromkeys(t.notes)]
    return lines + damage_lines(t)


def damage_lines(t: Table) -> list[str]:
    """What a table left out as damaged, and what to do about it (md notes; stderr for the rest)."""
    if not t.damaged:
        return []
    return ([f"Damaged, left out ({len(t.damaged)} runs; `gfexp store check --repair` re-queues them):"]
            + [f"- {line}" for line in t.damaged])


def _any_under_load(t: Table) -> bool:
    return any("load" in c.flags for c in t.cells.values())


def _markdown(t: Table) -> str:
    head = [t.row_header()] + [_header(t, c) for c in t.columns] + ["n"]
    align = [":--"] + ["--:"] * (len(head) - 1)
    lines = [_md_row(head), _md_row(align)]
    for row in t.rows:
        cells = [f"**{t.text(row, c)}**" if _is_best(t, row, c) else t.text(row, c) for c in t.columns]
        lines.append(_md_row([row] + cells + [t.n_text(row)]))
    caption = f"{t.caption}\n\n" if t.caption else ""
    return caption + "\n".join(lines) + "\n\n" + "\n".join(_notes(t)) + "\n"


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _tex(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("#", r"\#"),
                 ("_", r"\_"), ("$", r"\$")):
        text = text.replace(a, b)
    return text


def _tex_cell(t: Table, row: str, col: Column) -> str:
    text = t.text(row, col)
    text = "--" if text == MISSING else text.replace(" ± ", r" $\pm$ ").replace(f" {LOAD_MARK}", r"$^\dagger$")
    return rf"\textbf{{{text}}}" if _is_best(t, row, col) else text


def _latex(t: Table) -> str:
    """A booktabs tabular (inside a table float when the sweep gives a caption)."""
    spec = "l" + "r" * len(t.columns) + "r"
    lines = [rf"\begin{{tabular}}{{{spec}}}", r"\toprule"]
    if t.col_axes:
        spans, start = [], 2
        for group in dict.fromkeys(c.group for c in t.columns if c.group):
            width = sum(1 for c in t.columns if c.group == group)
            spans.append((group, start, width))
            start += width
        lines.append(" & ".join([""] + [rf"\multicolumn{{{w}}}{{c}}{{{_tex(g)}}}" for g, _, w in spans])
                     + r" \\")
        lines.append(" ".join(rf"\cmidrule(lr){{{s}-{s + w - 1}}}" for _, s, w in spans))
    names = [t.name(c, "latex", _tex) for c in t.columns]
    lines.append(" & ".join([t.row_header(_tex)] + names + ["$n$"]) + r" \\")
    lines.append(r"\midrule")
    for row in t.rows:
        cells = [_tex(row)] + [_tex_cell(t, row, c) for c in t.columns] + [t.n_text(row)]
        lines.append(" & ".join(cells) + r" \\")
    lines.append(r"\bottomrule")
    if _any_under_load(t):
        lines.append(rf"\multicolumn{{{len(t.columns) + 2}}}{{l}}{{\footnotesize $^\dagger$ {_tex(LOAD_NOTE)}}} \\")
    lines.append(r"\end{tabular}")
    body = "\n".join(lines)
    if t.caption:
        body = (f"\\begin{{table}}[t]\n\\centering\n\\caption{{{_tex(t.caption)}}}\n{body}\n"
                f"\\end{{table}}")
    return body + "\n"


def _csv(t: Table) -> str:
    """Long format, one line per (row, column group, metric): for scripts, not for reading. Keys
    stay raw; `label` is the header text (with the device of a timing), `paper_label` the paper's
    (its latency is on its own GPU); std is blank below two seeds, never 0."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    delta = ["delta", "delta_low", "delta_high", "delta_p"] if t.reference is not None else []
    writer.writerow(t.row_axes + t.col_axes + ["metric", "label", "mean", "std", "n", "paper",
                                               "paper_label"] + delta)
    for row in t.rows:
        for col in t.columns:
            if col.kind in ("paper", "delta"):
                continue
            cell = t.cells.get((row, col.group, col.metric), Cell([]))
            paper = t.paper.get(row, {}).get(col.metric, "")
            paper_label = "" if paper == "" else t.name(Column("", col.metric, "paper", col.goal))
            levels = _split(row, t.row_axes) + _split(col.group, t.col_axes)
            b = t.deltas.get((row, col.group, col.metric))
            diff = [_num(b.diff), _num(b.low), _num(b.high), _num(b.p)] if b else [""] * 4
            writer.writerow(levels + [col.metric, t.name(col), _num(cell.mean), _num(cell.std), cell.n,
                                      paper, paper_label] + diff[:len(delta)])
    return out.getvalue()


def _split(label: str, axes: list[str]) -> list[str]:
    if not axes:
        return []
    parts = label.split(" / ")
    return parts if len(parts) == len(axes) else [label] + [""] * (len(axes) - 1)


def _num(value: float | None) -> str:
    return "" if value is None else repr(round(value, 10))

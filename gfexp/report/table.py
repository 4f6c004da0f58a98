"""A sweep's comparison table, computed from the store alone: mean ± std over seeds, best in bold.

    table = build_table(sweep, store)          # rows/columns from the sweep's axes
    print(render(table, "latex"))              # md | latex (booktabs) | csv (long format)

Rows are the levels of `table.rows` (default: every axis except seeds and columns), column groups
the levels of `table.columns`, each group with every metric; `extras` (parameters, FLOPs, latency)
are means without bold; the paper's numbers (`table.paper`, by row label) sit beside ours.
An axis that is neither a row, a column nor the seed would mix configs in one cell: an error.
"""

from __future__ import annotations

import csv
import io
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from gfexp.config import read_yaml
from gfexp.errors import UserError
from gfexp.store import Store
from gfexp.sweep import Sweep

MISSING = "–"
FORMATS = ("md", "latex", "csv")


@dataclass
class Cell:
    values: list[float]

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float | None:
        return statistics.fmean(self.values) if self.values else None

    @property
    def std(self) -> float | None:
        """Sample standard deviation over seeds (0 for one seed)."""
        return statistics.stdev(self.values) if self.n > 1 else (0.0 if self.values else None)


@dataclass
class Column:
    group: str  # label of the column-axis levels ('' without column axes)
    metric: str
    kind: str  # metric | extra | paper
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

    def text(self, row: str, col: Column) -> str:
        """A cell as 'mean ± std' (or the plain number for extras and paper columns)."""
        if col.kind == "paper":
            value = self.paper.get(row, {}).get(col.metric)
            return MISSING if value is None else f"{value:.{self.digits}f}"
        cell = self.cells.get((row, col.group, col.metric))
        if cell is None or cell.mean is None:
            return MISSING
        if col.kind == "extra" or cell.n == 1:
            return f"{cell.mean:.{self.digits}f}"
        return f"{cell.mean:.{self.digits}f} ± {cell.std:.{self.digits}f}"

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
    col_axes = list(spec.columns)
    row_axes = list(spec.rows) or [a for a in sweep.axes if a != "seed" and a not in col_axes]
    _check_axes(sweep, row_axes, col_axes)
    cells, rows, groups, expected = _collect(sweep, store, row_axes, col_axes, metrics + spec.extras,
                                             spec.scale)
    paper = _paper(spec.paper, sweep.file)
    columns = []  # group-major, so each column group is contiguous (LaTeX \multicolumn spans)
    for g in groups:
        columns += [Column(g, m, "metric", goals.get(m)) for m in metrics]
        columns += [Column(g, m, "extra") for m in spec.extras]
    columns += [Column("", m, "paper") for m in metrics if any(m in paper.get(r, {}) for r in rows)]
    table = Table(row_axes, col_axes, rows, columns, cells, paper, expected, spec.digits, spec.caption)
    table.best = _best(table)
    return table


def _check_axes(sweep: Sweep, row_axes: list[str], col_axes: list[str]) -> None:
    for axis, levels in sweep.axes.items():
        if axis != "seed" and axis not in row_axes + col_axes and len(levels) > 1:
            raise UserError(f"axis '{axis}' has {len(levels)} levels but is neither a row nor a "
                            "column: its runs would be averaged together", file=sweep.file,
                            key="table.rows", value=row_axes, allowed=[a for a in sweep.axes if a != "seed"])


def _label(run, axes: list[str]) -> str:
    return " / ".join(run.axes[a] for a in axes)


def _collect(sweep: Sweep, store: Store, row_axes, col_axes, names, scale: dict[str, float]):
    cells: dict[tuple[str, str, str], Cell] = {}
    rows: dict[str, None] = {}
    groups: dict[str, None] = {}
    expected: dict[str, int] = {}
    for run in sweep.runs:
        row, group = _label(run, row_axes), _label(run, col_axes)
        rows[row], groups[group] = None, None
        expected[row] = expected.get(row, 0) + 1
        done = store.state(run.id) == "done" if store.run_dir(run.id).is_dir() else False
        metrics = (store.metrics(run.id) or {}) if done else {}
        for name in names:
            cell = cells.setdefault((row, group, name), Cell([]))
            if name in metrics:
                cell.values.append(float(metrics[name]) * scale.get(name, 1.0))
    n_groups = max(1, len(groups))
    expected = {r: n // n_groups for r, n in expected.items()}
    return cells, list(rows), list(groups), expected


def _paper(source, sweep_file: str | None) -> dict[str, dict[str, float]]:
    if source is None:
        return {}
    if isinstance(source, dict):
        return source
    # "file.yaml#section" picks one table of a file holding several (baselines/paper.yaml).
    file, _, section = str(source).partition("#")
    path = Path(file)
    if not path.is_absolute() and sweep_file:
        path = Path(sweep_file).parent / path
    data = read_yaml(path)
    if section:
        if not isinstance(data, dict) or section not in data:
            raise UserError("no such table in the paper numbers", file=str(path), key="table.paper",
                            value=section, allowed=sorted(data) if isinstance(data, dict) else [])
        data = data[section]
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise UserError("paper numbers must map row label -> {metric: value}", file=str(path),
                        key="table.paper")
    return data


def _best(table: Table) -> dict[tuple[str, str], set[str]]:
    best = {}
    for col in table.columns:
        if col.kind != "metric" or col.goal is None:
            continue
        means = {r: table.cells[(r, col.group, col.metric)].mean for r in table.rows
                 if (r, col.group, col.metric) in table.cells}
        means = {r: m for r, m in means.items() if m is not None}
        if len(means) < 2:
            continue
        target = max(means.values()) if col.goal == "max" else min(means.values())
        best[(col.group, col.metric)] = {r for r, m in means.items() if round(m - target, 12) == 0}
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


def _header(col: Column) -> str:
    name = f"{col.metric} (paper)" if col.kind == "paper" else col.metric
    return f"{col.group} / {name}" if col.group else name


def _is_best(table: Table, row: str, col: Column) -> bool:
    return row in table.best.get((col.group, col.metric), set())


def _markdown(t: Table) -> str:
    head = [" / ".join(t.row_axes) or "run"] + [_header(c) for c in t.columns] + ["n"]
    align = [":--"] + ["--:"] * (len(head) - 1)
    lines = [_md_row(head), _md_row(align)]
    for row in t.rows:
        cells = [f"**{t.text(row, c)}**" if _is_best(t, row, c) else t.text(row, c) for c in t.columns]
        lines.append(_md_row([row] + cells + [t.n_text(row)]))
    caption = f"{t.caption}\n\n" if t.caption else ""
    return caption + "\n".join(lines) + "\n"


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _tex(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("#", r"\#"),
                 ("_", r"\_"), ("$", r"\$")):
        text = text.replace(a, b)
    return text


def _tex_cell(t: Table, row: str, col: Column) -> str:
    text = t.text(row, col)
    text = "--" if text == MISSING else text.replace(" ± ", r" $\pm$ ")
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
    names = [_tex(f"{c.metric} (paper)" if c.kind == "paper" else c.metric) for c in t.columns]
    lines.append(" & ".join([_tex(" / ".join(t.row_axes) or "run")] + names + ["$n$"]) + r" \\")
    lines.append(r"\midrule")
    for row in t.rows:
        cells = [_tex(row)] + [_tex_cell(t, row, c) for c in t.columns] + [t.n_text(row)]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    body = "\n".join(lines)
    if t.caption:
        body = (f"\\begin{{table}}[t]\n\\centering\n\\caption{{{_tex(t.caption)}}}\n{body}\n"
                f"\\end{{table}}")
    return body + "\n"


def _csv(t: Table) -> str:
    """Long format, one line per (row, column group, metric): for scripts, not for reading."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(t.row_axes + t.col_axes + ["metric", "mean", "std", "n", "paper"])
    for row in t.rows:
        for col in t.columns:
            if col.kind == "paper":
                continue
            cell = t.cells.get((row, col.group, col.metric), Cell([]))
            paper = t.paper.get(row, {}).get(col.metric, "")
            levels = _split(row, t.row_axes) + _split(col.group, t.col_axes)
            writer.writerow(levels + [col.metric, _num(cell.mean), _num(cell.std), cell.n, paper])
    return out.getvalue()


def _split(label: str, axes: list[str]) -> list[str]:
    if not axes:
        return []
    parts = label.split(" / ")
    return parts if len(parts) == len(axes) else [label] + [""] * (len(axes) - 1)


def _num(value: float | None) -> str:
    return "" if value is None else repr(round(value, 10))

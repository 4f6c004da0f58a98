"""Which of the paper's orderings a table's runs reproduce, by the paired bootstrap of the tables.

    found = orderings(sweep, store)              # every pair of rows with the paper's number
    for o in found: print(o.a, o.b, o.verdict)   # 'holds', 'reversed, inside the noise', ...

For every two rows of a table that the paper gives a number on the headline metric (EPDMS, else
PDMS, else the table's first metric; the first of them the paper has), in each column group: the paper's order (A at least as good
as B) against ours, A minus B in the table's units with its 95 % interval (significance.py, seed 0,
2000 replicates: the tables' own numbers). An ordering *holds* when our interval lies on the
paper's side of 0, is *reversed* when it lies on the other, and is *inside the noise* when it
holds 0; a paper tie is only ever "inside the noise" or "differs". Rows scored on other scenes,
or without per-scene scores, are "not tested".
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from gfexp.errors import UserError
from gfexp.report.significance import Bootstrap, compare_rows, row_scores
from gfexp.report.table import build_table, paper_numbers
from gfexp.store import Store
from gfexp.sweep import Sweep

HEADLINES = ("epdms", "pdms")


@dataclass(frozen=True)
class Ordering:
    group: str  # column group ('' without column axes)
    metric: str
    a: str  # the row the paper puts first (at least as good as b)
    b: str
    paper_a: float
    paper_b: float
    ours: Bootstrap | None  # a - b in the table's units, in the goal's direction; None: not tested
    goal: str = "max"
    why_not: str = ""  # why it was not tested

    @property
    def paper_tie(self) -> bool:
        return self.paper_a == self.paper_b

    @property
    def verdict(self) -> str:
        if self.ours is None:
            return f"not tested ({self.why_not})"
        sign = 1 if self.goal == "max" else -1
        low, high = sorted((sign * self.ours.low, sign * self.ours.high))
        if self.paper_tie:
            return "a tie in the paper, inside the noise here" if low <= 0 <= high else \
                "a tie in the paper, differs here"
        if low > 0:
            return "holds"
        if high < 0:
            return "reversed"
        side = "holds on the mean" if sign * self.ours.diff > 0 else "reversed on the mean"
        return f"{side}, inside the noise"


def headline(sweep: Sweep) -> str:
    """The metric an agreement is judged on: EPDMS, else PDMS, else the table's first metric, taking
    the first of those the paper gives a number on (Table 3 has DS, not EPDMS)."""
    spec = sweep.spec.table
    shown = spec.metrics or [m.name for m in sweep.spec.metrics]
    ordered = [m for m in HEADLINES if m in shown] + [m for m in shown if m not in HEADLINES]
    papered = set()
    if spec.paper is not None:
        papered = {m for numbers in paper_numbers(spec.paper, sweep.file).values() for m in numbers}
    return next((m for m in ordered if m in papered), ordered[0])


def orderings(sweep: Sweep, store: Store, metric: str | None = None) -> list[Ordering]:
    """Every pair of rows with the paper's number on `metric` (default `headline`), per group."""
    metric = metric or headline(sweep)
    table = build_table(sweep, store)
    goal = next((m.goal for m in sweep.spec.metrics if m.name == metric), "max")
    scale = sweep.spec.table.scale.get(metric, 1.0)
    papered = [r for r in table.rows if metric in table.paper.get(r, {})]
    groups = list(dict.fromkeys(c.group for c in table.columns if c.kind == "metric"))
    found = []
    for group, (x, y) in itertools.product(groups, itertools.combinations(papered, 2)):
        a, b = _paper_order(x, y, table.paper, metric, goal)
        ours, why = _ours(sweep, store, a, b, group, metric, scale)
        found.append(Ordering(group, metric, a, b, table.paper[a][metric], table.paper[b][metric],
                              ours, goal, why))
    # A column group that has no per-scene `metric` at all (Table 3's open-loop group has no DS) says
    # nothing about the paper: leave it out, unless no group has one (then the table says why).
    tested = {o.group for o in found if o.ours is not None}
    return [o for o in found if o.group in tested] if tested else found


def _paper_order(x: str, y: str, paper: dict, metric: str, goal: str) -> tuple[str, str]:
    px, py = paper[x][metric], paper[y][metric]
    better = px > py if goal == "max" else px < py
    return (x, y) if better or px == py else (y, x)


def _ours(sweep: Sweep, store: Store, a: str, b: str, group: str, metric: str,
          scale: float) -> tuple[Bootstrap | None, str]:
    try:
        ra, rb = (row_scores(sweep, store, r, group or None) for r in (a, b))
        result = compare_rows(ra, rb, [metric]).get(metric)
    except UserError as exc:
        return None, str(exc).split(": ", 1)[-1]
    if result is None:
        return None, f"no per-scene {metric}"
    return result.scaled(scale), ""

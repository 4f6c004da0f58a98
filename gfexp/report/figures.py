"""The report's figures, each a function of plain numbers returning a matplotlib Figure (Agg).

    curves_figure({"flatten / mlp": [("seed 0", EpochCurves(...)), ...]})  # one panel per config
    cost_figure([("Latency (ms, CPU)", points), ("Params (M)", points)])   # EPDMS vs cost, Pareto
    submetric_figure({"flatten": {"nc": (0.98, 0.01), ...}})               # one bar series per row
    failures_figure([[BevCase, ...], ...], ["NC", ...])                     # paper Figure 6
    gaussians_figure(bev_target, blocks)                                   # paper Figure 3

Nothing here reads the store or runs a model (gfexp/report/page.py does), so every figure can be
checked from the numbers it was given. BEV panels are drawn as `gfexp data show` draws them:
forward (+x) up, left (+y) on the left, metres in the ego frame.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.colors import ListedColormap, to_rgba  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Ellipse, Polygon  # noqa: E402

from gfexp.data.contract import BEV_RANGE_M, LIDAR_RANGE_M  # noqa: E402
from gfexp.data.records import AgentType  # noqa: E402
from gfexp.tracking import EpochCurves  # noqa: E402
from gfexp.viz.scene import EgoScene  # noqa: E402
from gfexp.viz.show import BEV_RGB  # noqa: E402

# The paper's EPDMS sub-metric columns, in its order (NAVSIM v2: multipliers, then weighted terms).
SUBMETRICS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")
PANEL_IN = 3.6  # inches per panel side
AGENT_RGB = {AgentType.VEHICLE: BEV_RGB[5], AgentType.PEDESTRIAN: BEV_RGB[6], AgentType.STATIC: BEV_RGB[4]}
PLAN_COLOR, EXPERT_COLOR = "#d62728", "#2ca02c"


def png(fig: Figure, dpi: int = 90) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _grid(n: int, ncols: int = 3, size: float = PANEL_IN, square: bool = False) -> tuple[Figure, list]:
    """A figure with n panels on a grid of at most `ncols` columns (extra cells hidden)."""
    cols = max(1, min(ncols, n))
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(size * cols, size * rows * (1.08 if square else 0.75)), layout="constrained")
    axes = [fig.add_subplot(rows, cols, i + 1) for i in range(n)]
    return fig, axes


# ---- training curves ---------------------------------------------------------------------------


def curves_figure(panels: dict[str, list[tuple[str, EpochCurves]]]) -> Figure:
    """One panel per config, its seeds overlaid: the epoch's mean training loss (solid) and the
    validation loss (dashed), one colour per seed."""
    fig, axes = _grid(len(panels))
    for ax, (title, runs) in zip(axes, panels.items()):
        for k, (name, curves) in enumerate(runs):
            color = f"C{k % 10}"
            for series, style, what in ((curves.train, "-", "train"), (curves.val, "--", "val")):
                if series:
                    epochs = sorted(series)
                    ax.plot(epochs, [series[e] for e in epochs], style, color=color, marker="o", ms=3,
                            label=" ".join(p for p in (name, what) if p))
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("epoch")
        ax.set_ylabel("total loss")
        ax.legend(fontsize=7)
    return fig


# ---- EPDMS against cost ------------------------------------------------------------------------


@dataclass
class Point:
    label: str
    cost: float
    score: float


def pareto_front(points: list[Point]) -> list[int]:
    """Indices of the points no other point dominates (cost no higher and score no lower, one of
    them strictly), by increasing cost: the configurations worth their cost."""
    front = [i for i, p in enumerate(points)
             if not any(q.cost <= p.cost and q.score >= p.score and (q.cost, q.score) != (p.cost, p.score)
                        for q in points)]
    return sorted(front, key=lambda i: (points[i].cost, -points[i].score))


def cost_figure(panels: list[tuple[str, list[Point]]], score_label: str = "EPDMS (%)") -> Figure:
    """One panel per cost: every row a grey dot labelled with its name, the Pareto front in red
    (stars joined by a step line: the best score reachable at each cost)."""
    fig, axes = _grid(len(panels), ncols=2, size=4.6)
    for ax, (cost_label, points) in zip(axes, panels):
        front = pareto_front(points)
        others = [p for i, p in enumerate(points) if i not in front]
        ax.scatter([p.cost for p in others], [p.score for p in others], color="0.5", label="dominated")
        best = [points[i] for i in front]
        ax.plot([p.cost for p in best], [p.score for p in best], "*-", color="#d62728", ms=11,
                drawstyle="steps-post", label="Pareto front")
        for p in points:
            ax.annotate(p.label, (p.cost, p.score), textcoords="offset points", xytext=(4, 4), fontsize=7)
        ax.set_xlabel(cost_label)
        ax.set_ylabel(score_label)
        ax.legend(fontsize=7)
    return fig


# ---- sub-metrics -------------------------------------------------------------------------------


def submetric_figure(rows: dict[str, dict[str, tuple[float, float | None]]],
                     names: dict[str, str] | None = None) -> Figure:
    """Grouped bars: one series per row, one group per sub-metric (mean over seeds in percent,
    the seeds' std as an error bar where there are two or more)."""
    fig = Figure(figsize=(min(14.0, 3.0 + 0.3 * len(SUBMETRICS) * max(1, len(rows))), 4.0),
                 layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(rows))
    x = np.arange(len(SUBMETRICS))
    for k, (label, values) in enumerate(rows.items()):
        means = [100 * values[m][0] if m in values else np.nan for m in SUBMETRICS]
        # nan: no error bar where a row has a single seed (its std is undefined, not 0)
        stds = [100 * values[m][1] if m in values and values[m][1] is not None else np.nan for m in SUBMETRICS]
        ax.bar(x + (k - (len(rows) - 1) / 2) * width, means, width, yerr=stds, capsize=2, label=label)
    ax.set_xticks(x, [(names or {}).get(m, m.upper()) for m in SUBMETRICS])
    ax.set_ylabel("mean over scenes (%)")
    ax.set_ylim(0, 105)
    fig.legend(loc="outside upper center", fontsize=8, ncols=min(6, max(1, len(rows))))
    return fig


# ---- BEV scenes (failure mining) -----------------------------------------------------------------


@dataclass
class BevCase:
    scene: EgoScene
    expert: np.ndarray  # [T, >= 2] ego frame
    plan: np.ndarray  # [T, >= 2] ego frame, what the planner drove
    title: str


def _yx(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego (x, y) as plot coordinates: horizontal y (inverted axis: left is left), vertical x."""
    xy = np.asarray(xy)
    return xy[..., 1], xy[..., 0]


def _ring(ring: np.ndarray, **style) -> Polygon:
    return Polygon(np.c_[ring[:, 1], ring[:, 0]], closed=True, **style)


def draw_bev(ax, case: BevCase) -> None:
    """The scene at t = 0 (drivable area, walkways and crossings, lane centrelines, agent boxes,
    the ego), the expert's and the planner's trajectories from the ego's rear axle."""
    s = case.scene
    for ring in s.drivable:
        ax.add_patch(_ring(ring, facecolor="0.88", edgecolor="none", zorder=0))
    for ring in s.holes:
        ax.add_patch(_ring(ring, facecolor="white", edgecolor="none", zorder=0))
    for ring in s.layers.get("walkways", []) + s.layers.get("crosswalks", []):
        ax.add_patch(_ring(ring, facecolor=BEV_RGB[2], edgecolor="none", alpha=0.6, zorder=1))
    for lane in s.lanes:
        ax.plot(*_yx(lane), color="0.6", lw=0.6, ls=":", zorder=2)
    for corners, kind in zip(s.boxes, s.kinds):
        ax.add_patch(_ring(corners, facecolor=AGENT_RGB[kind], edgecolor="k", lw=0.5, zorder=3))
    ax.add_patch(_ring(s.ego, facecolor="none", edgecolor="k", lw=1.0, zorder=3))
    for poses, color, name in ((case.expert, EXPERT_COLOR, "expert"), (case.plan, PLAN_COLOR, "plan")):
        path = np.vstack([np.zeros((1, 2)), np.asarray(poses)[:, :2]])
        ax.plot(*_yx(path), "-o", color=color, ms=2.5, lw=1.6, label=name, zorder=4)
    _frame(ax, np.vstack([case.expert[:, :2], case.plan[:, :2], np.zeros((1, 2))]))
    ax.set_title(case.title, fontsize=8)


def _frame(ax, xy: np.ndarray, margin: float = 8.0, half: float = 16.0) -> None:
    """A square view around the trajectories, at least 2 * `half` metres wide, left on the left."""
    lo, hi = xy.min(0) - margin, xy.max(0) + margin
    centre, size = (lo + hi) / 2, max(half, float((hi - lo).max()) / 2)
    ax.set_xlim(centre[1] + size, centre[1] - size)
    ax.set_ylim(centre[0] - size, centre[0] + size)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def failures_figure(grid: list[list[BevCase]], row_titles: list[str]) -> Figure:
    """Rows: sub-metrics, worst scene first along the row; empty cells (fewer failures) hidden."""
    cols = max(len(r) for r in grid)
    fig = Figure(figsize=(PANEL_IN * cols, PANEL_IN * len(grid)), layout="constrained")
    for i, (cases, name) in enumerate(zip(grid, row_titles)):
        for j, case in enumerate(cases):
            ax = fig.add_subplot(len(grid), cols, i * cols + j + 1)
            draw_bev(ax, case)
            if j == 0:
                ax.set_ylabel(f"{name}\nx (m)", fontsize=9)
    if grid and grid[0]:
        fig.axes[0].legend(fontsize=7, loc="lower right")
    return fig


# ---- Gaussians (paper Figure 3) ------------------------------------------------------------------


def gaussian_ellipse(mean, scale, rotation, **style) -> Ellipse:
    """The 1-sigma ellipse of a 2D Gaussian (ego mean (x, y), scales along its own axes, rotation
    (sin, cos) of its first axis from +x) in plot coordinates (y, x): swapping the axes mirrors
    angles, so the first axis, at angle theta from +x, is at 90 deg - theta from the plot's
    horizontal."""
    s, c = rotation
    return Ellipse((mean[1], mean[0]), 2 * scale[0], 2 * scale[1], angle=math.degrees(math.atan2(c, s)), **style)


def gaussians_figure(target: np.ndarray, blocks: list[dict[str, np.ndarray]], titles: list[str]) -> Figure:
    """One panel per block (`gfexp.viz.model.gaussian_blocks`: means, scales, rotations, labels,
    opacity): each Gaussian's 1-sigma ellipse, coloured by its most likely class, alpha by its
    opacity, over the semantic BEV target (x 0..32 m ahead; the Gaussians cover the LiDAR range)."""
    fig, axes = _grid(len(blocks), ncols=min(3, len(blocks)), square=True)
    r = BEV_RANGE_M
    for ax, g, title in zip(axes, blocks, titles):
        ax.imshow(target, cmap=ListedColormap(BEV_RGB), vmin=-0.5, vmax=len(BEV_RGB) - 0.5, origin="lower",
                  extent=(-r, r, 0, r), interpolation="nearest", alpha=0.55)
        alpha = np.clip(g["opacity"], 0.1, 1.0)
        faces = [to_rgba(BEV_RGB[int(k)], 0.6 * a) for k, a in zip(g["labels"], alpha)]
        ellipses = [gaussian_ellipse(m, s, q) for m, s, q in zip(g["means"], g["scales"], g["rotations"])]
        ax.add_collection(PatchCollection(ellipses, facecolors=faces, edgecolors=[f[:3] for f in faces],
                                          linewidths=0.4, match_original=False))
        ax.set_xlim(LIDAR_RANGE_M, -LIDAR_RANGE_M)
        ax.set_ylim(-LIDAR_RANGE_M, LIDAR_RANGE_M)
        ax.set_aspect("equal")
        ax.set_title(f"{title} ({len(ellipses)} Gaussians)", fontsize=9)
        ax.tick_params(labelsize=6)
    return fig

"""The report's figures from hand-made numbers: panels, lines and bars hold exactly what they were
given, the Pareto front is the non-dominated set, a Gaussian's ellipse is its 1-sigma outline."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.collections import PatchCollection
from matplotlib.container import BarContainer

from gfexp.report.figures import (SUBMETRICS, BevCase, Point, cost_figure, curves_figure,
                                  failures_figure, gaussian_ellipse, gaussians_figure, pareto_front,
                                  submetric_figure)
from gfexp.report.page import worst_scenes
from gfexp.tracking import EpochCurves
from gfexp.viz.rerun import gaussian_outlines
from gfexp.viz.scene import EgoScene
from gfexp.data.records import AgentType


def test_pareto_front_is_the_non_dominated_points_by_cost():
    pts = [Point("a", 10, 80), Point("b", 5, 70), Point("c", 20, 79), Point("d", 5, 60), Point("e", 30, 90),
           Point("f", 10, 80)]  # f ties a: neither dominates the other
    assert pareto_front(pts) == [1, 0, 5, 4]
    assert pareto_front([Point("x", 1, 1)]) == [0]
    assert pareto_front([]) == []


def test_cost_figure_draws_the_front_as_a_step_line_and_the_rest_grey():
    pts = [Point("cheap", 1.0, 50.0), Point("bad", 2.0, 40.0), Point("best", 3.0, 90.0)]
    fig = cost_figure([("Latency (ms, CPU)", pts), ("Params (M)", pts[:2])])
    lat, par = fig.axes
    (front,) = lat.lines
    assert list(front.get_xdata()) == [1.0, 3.0] and list(front.get_ydata()) == [50.0, 90.0]
    assert front.get_drawstyle() == "steps-post"
    assert lat.collections[0].get_offsets().tolist() == [[2.0, 40.0]]
    assert [t.get_text() for t in lat.texts] == ["cheap", "bad", "best"]
    assert list(par.lines[0].get_xdata()) == [1.0] and par.get_xlabel() == "Params (M)"


def test_curves_one_panel_per_config_seeds_overlaid():
    a = EpochCurves(train={1: 3.0, 2: 2.0, 3: 1.5}, val={1: 3.5, 3: 2.5})
    b = EpochCurves(train={1: 2.8, 2: 2.1})  # no validation split
    fig = curves_figure({"flatten": [("seed 0", a), ("seed 1", b)], "bev": [("", a)]})
    flat, bev = fig.axes
    assert flat.get_title() == "flatten"
    assert [line.get_label() for line in flat.lines] == ["seed 0 train", "seed 0 val", "seed 1 train"]
    assert list(flat.lines[1].get_xdata()) == [1, 3] and list(flat.lines[1].get_ydata()) == [3.5, 2.5]
    assert flat.lines[0].get_color() == flat.lines[1].get_color() != flat.lines[2].get_color()
    assert flat.lines[1].get_linestyle() == "--"
    assert [line.get_label() for line in bev.lines] == ["train", "val"]


def test_submetric_bars_one_series_per_row_std_only_with_seeds():
    rows = {"flatten": {m: (0.5, 0.1) for m in SUBMETRICS}, "gaussian": {"nc": (1.0, None), "ep": (0.25, None)}}
    (ax,) = submetric_figure(rows).axes
    bars = [c for c in ax.containers if isinstance(c, BarContainer)]
    assert [b.get_label() for b in bars] == ["flatten", "gaussian"] and all(len(b) == len(SUBMETRICS) for b in bars)
    assert [p.get_height() for p in bars[0]] == pytest.approx([50.0] * len(SUBMETRICS))
    heights = [p.get_height() for p in bars[1]]
    assert heights[SUBMETRICS.index("nc")] == 100.0 and heights[SUBMETRICS.index("ep")] == 25.0
    assert sum(math.isnan(h) for h in heights) == len(SUBMETRICS) - 2  # absent: no bar, not 0
    segments = bars[0].errorbar.lines[2][0].get_segments()
    assert [s[:, 1].tolist() for s in segments][0] == pytest.approx([40.0, 60.0])  # mean ± std
    assert np.isnan(bars[1].errorbar.lines[2][0].get_segments()[0]).all()  # one seed: no error bar


def test_a_gaussians_ellipse_is_its_1_sigma_outline():
    rng = np.random.default_rng(0)
    means, scales = rng.uniform(-20, 20, (5, 2)), rng.uniform(0.5, 4, (5, 2))
    theta = rng.uniform(-np.pi, np.pi, 5)
    rot = np.stack([np.sin(theta), np.cos(theta)], -1)
    outlines = gaussian_outlines(means, scales, rot)  # ego (x, y), the rerun recording's outlines
    for m, s, q, outline in zip(means, scales, rot, outlines):
        e = gaussian_ellipse(m, s, q)
        unit = e.get_patch_transform().inverted().transform(outline[:, ::-1])  # plot coords are (y, x)
        assert np.linalg.norm(unit, axis=1) == pytest.approx(np.ones(len(outline)))
        # and the outline's first point is the end of the first axis (not the second)
        assert unit[0] == pytest.approx([1.0, 0.0], abs=1e-9)


def test_gaussians_figure_one_panel_per_block_over_the_target():
    target = np.zeros((8, 16), dtype=int)
    block = {"means": np.array([[5.0, 2.0], [10.0, -3.0]]), "scales": np.ones((2, 2)),
             "rotations": np.array([[0.0, 1.0], [1.0, 0.0]]), "labels": np.array([1, 5]),
             "opacity": np.array([0.9, 0.05])}
    fig = gaussians_figure(target, [block, block, block], ["initialisation", "after block 1", "after block 2"])
    assert [ax.get_title() for ax in fig.axes] == [f"{t} (2 Gaussians)" for t in
                                                   ("initialisation", "after block 1", "after block 2")]
    (coll,) = [c for c in fig.axes[0].collections if isinstance(c, PatchCollection)]
    faces = coll.get_facecolors()
    assert faces[0][3] == pytest.approx(0.6 * 0.9) and faces[1][3] == pytest.approx(0.6 * 0.1)  # floored
    assert fig.axes[0].images[0].get_extent() == [-32.0, 32.0, 0.0, 32.0]
    assert fig.axes[0].get_xlim() == (32.0, -32.0)  # left (+y) on the left


def _scene() -> EgoScene:
    square = np.array([[-5.0, -5.0], [40.0, -5.0], [40.0, 5.0], [-5.0, 5.0]])
    return EgoScene(lanes=[np.array([[0.0, 0.0], [40.0, 0.0]])], drivable=[square], holes=[],
                    layers={"walkways": [], "crosswalks": [square / 5], "intersections": []},
                    boxes=np.array([[[12.0, 1.0], [12.0, -1.0], [8.0, -1.0], [8.0, 1.0]]]),
                    kinds=[AgentType.VEHICLE])


def test_a_bev_panel_draws_the_scene_the_plan_and_the_expert_left_on_the_left():
    plan = np.c_[np.linspace(1, 8, 8), np.linspace(0.5, 4, 8), np.zeros(8)]
    expert = np.c_[np.linspace(2, 16, 8), np.zeros(8), np.zeros(8)]
    fig = failures_figure([[BevCase(_scene(), expert, plan, "t-1 (merge)")]], ["NC"])
    (ax,) = fig.axes
    lines = {line.get_label(): line for line in ax.lines}
    assert list(lines["plan"].get_xdata()) == [0.0, *plan[:, 1]]  # horizontal: y
    assert list(lines["plan"].get_ydata()) == [0.0, *plan[:, 0]]  # vertical: x
    assert list(lines["expert"].get_ydata()) == [0.0, *expert[:, 0]]
    assert len(ax.patches) == 4  # drivable, crosswalk, one agent, the ego
    agent = ax.patches[2].get_xy()[:4]
    assert agent.tolist() == [[1.0, 12.0], [-1.0, 12.0], [-1.0, 8.0], [1.0, 8.0]]
    left, right = ax.get_xlim()
    assert left > right  # +y shown on the left, as gfexp data show draws it
    assert ax.get_ylabel() == "NC\nx (m)" and ax.get_title() == "t-1 (merge)"


def test_failure_grid_rows_are_sub_metrics_worst_first():
    case = BevCase(_scene(), np.zeros((8, 3)), np.zeros((8, 3)), "")
    fig = failures_figure([[case, case], [case]], ["NC", "EP"])
    assert len(fig.axes) == 3
    assert [ax.get_subplotspec().rowspan.start for ax in fig.axes] == [0, 0, 1]


def test_worst_scenes_are_the_lowest_below_1_ties_by_epdms_then_token():
    rows = [{"token": "a", "nc": "1.0", "epdms": "0.9"}, {"token": "b", "nc": "0.5", "epdms": "0.4"},
            {"token": "c", "nc": "0.0", "epdms": "0.1"}, {"token": "d", "nc": "0.5", "epdms": "0.2"},
            {"token": "e", "nc": "0.5", "epdms": "0.2"}]
    assert [r["token"] for r in worst_scenes(rows, "nc", 3)] == ["c", "d", "e"]
    assert [r["token"] for r in worst_scenes(rows, "nc", 10)] == ["c", "d", "e", "b"]  # never a scene at 1
    assert worst_scenes([rows[0]], "nc", 2) == []


def test_draw_bev_frames_long_trajectories():
    far = np.c_[np.linspace(5, 60, 8), np.zeros(8), np.zeros(8)]
    fig = failures_figure([[BevCase(_scene(), far, far, "")]], ["EP"])
    bottom, top = fig.axes[0].get_ylim()
    assert bottom <= -8.0 and top >= 68.0  # the whole plan and its margin are in view
    assert fig.axes[0].get_aspect() == 1.0  # metres are metres both ways

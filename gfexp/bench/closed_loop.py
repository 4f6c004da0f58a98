"""`gfexp bench closed_loop`: simulated seconds per wall second per core, sensors rendered.

Drives a route set (default `ci`: one route per scenario kind) with a baseline planner (default
constant_velocity), exactly as `gfexp eval --closed-loop` does: every 0.5 s the contract's Features
are rendered at the preset (cameras, LiDAR), the planner plans, the LQR tracks for 5 steps while
the traffic reacts. "Per core" divides by the process CPU time (every thread counted), so the
figure does not depend on what else runs; the wall-clock rate is reported beside it. The issue's
aim is >= 1 at the tiny preset.
"""

from __future__ import annotations

import argparse
import time

from gfexp.bench import Figure


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--routes", default="ci", help="route set (ci, default, full, easy)")
    parser.add_argument("--planner", default="constant_velocity", help="baseline planner that drives")
    parser.add_argument("--preset", default="tiny", help="sensor sizes: tiny, small, paper")


def run(args: argparse.Namespace) -> list[Figure]:
    from gfexp.config import ExperimentConfig
    from gfexp.configbase import Component
    from gfexp.data.contract import Preset
    from gfexp.eval.closed_loop import aggregate_routes, baseline_driver, drive_routes, route_set
    from gfexp.eval.config import ClosedLoopConfig
    from gfexp.eval.planners import build_planner, planner_class

    Preset.get(args.preset)  # a bad name fails before any driving
    routes = route_set(args.routes, key="--routes")
    data = ExperimentConfig().data.model_copy(update={"preset": args.preset})
    planner_class(args.planner, key="--planner")  # an unknown name lists the planners
    planner = build_planner(Component(name=args.planner))
    if planner.learns:
        from gfexp.errors import UserError

        raise UserError("the bench drives a planner that needs no training", key="--planner", value=args.planner)
    driver = baseline_driver(planner, args.planner)
    cpu, wall = time.process_time(), time.perf_counter()
    results = drive_routes(routes, driver, ClosedLoopConfig(), data)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    m = aggregate_routes(results)
    note = f"{len(routes)} routes ({args.routes}), {args.planner}, preset {args.preset}; DS {100 * m['ds']:.1f}"
    return [
        Figure("closed_loop/sim_s_per_wall_s", m["sim_s"] / cpu, "sim s/s/core", None, note),
        Figure("closed_loop/sim_s_per_wall_s_wall", m["sim_s"] / wall, "sim s/s", None,
               "wall clock, this machine's load"),
        Figure("closed_loop/sim_s", m["sim_s"], "s", None, "simulated seconds driven"),
    ]

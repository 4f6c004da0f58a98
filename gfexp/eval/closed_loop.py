"""Closed-loop evaluation: planners drive the world's routes; a CARLA-leaderboard-style score.

    result = drive_route(route, driver, ClosedLoopConfig(), data_cfg)   # one route -> RouteResult
    metrics = aggregate_routes(results)                                 # DS, SR, per ability, /km

Every `replan_steps` 10 Hz steps (2 Hz) the driver gets the contract's `Features` rendered by the
world's own sensor code (`sample.build_features`, the dataset's preset and sensors) from the
current snapshot, plus that record; its 8-pose plan is tracked by the LQR on the kinematic
bicycle (`World.step`), while the traffic reacts (IDM vehicles, waiting pedestrians, lights).

A route ends when the ego reaches its goal (`completed`), collides (`collision`: the world has
no contact physics, so the boxes would overlap from then on), runs out of time (`timeout`:
timeout_s + length / timeout_speed), makes less than blocked_m of progress in blocked_s
(`blocked`), or its rear axle gets farther than route_deviation_m from the route
(`route_deviation`).

Score of a route, as the leaderboard: DS = RC x IP, route completion RC (share of the route's
length driven along it, in [0, 1]) times the infraction penalty IP = the product of one
coefficient per infraction (`eval.closed_loop.penalties`). A route succeeds when it is completed
with no infraction (IP = 1), as Bench2Drive's success rate.

Privileged drivers (pdm_closed, expert) get the record with a future filled in: the agents at
constant velocity from now (PDM-Closed's own forecast: the real future depends on the ego) and
the ego's future from the open-loop expert's log of the same episode (expert replay follows the
log by time, as nuPlan's log-replay ego).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from gfexp.data.records import CURRENT_INDEX, NUM_STEPS, LightState, SceneRecord
from gfexp.eval.config import ClosedLoopConfig, Penalties
from gfexp.world.routes import ABILITIES, ROUTE_SETS, Route, route_set  # noqa: F401  (ROUTE_SETS: for the CLI)

INFRACTIONS = ("pedestrian", "vehicle", "static", "red_light", "stop_sign", "off_road", "route_deviation")
COLLISION_KIND = {"PEDESTRIAN": "pedestrian", "VEHICLE": "vehicle", "STATIC": "static"}  # AgentType names
ENDS = ("completed", "collision", "timeout", "blocked", "route_deviation")

# A driver: (Features, record) -> plan [8, 3] in the current ego frame.
Plan = Callable[[object, SceneRecord], np.ndarray]


@dataclass
class Driver:
    plan: Plan
    privileged: bool = False  # gets the record with a filled future (see the module docstring)
    name: str = "planner"


@dataclass
class RouteResult:
    route: str
    kind: str
    ability: str | None
    seed: int
    rc: float  # route completion [0, 1]
    ip: float  # infraction penalty (product of coefficients)
    ds: float  # rc * ip
    sr: float  # 1.0 when completed with no infraction
    end: str  # one of ENDS
    length_m: float
    driven_m: float  # route progress when it ended (m)
    sim_s: float
    infractions: dict[str, int] = field(default_factory=dict)

    def as_row(self) -> dict:
        row = {k: v for k, v in asdict(self).items() if k != "infractions"}
        row["token"] = row.pop("route")
        row["scenario"] = row.pop("kind")
        row["ability"] = row["ability"] or ""
        row.update({f"n_{k}": self.infractions.get(k, 0) for k in INFRACTIONS})
        return row


ROW_FIELDS = ["token", "scenario", "ability", "seed", "ds", "rc", "ip", "sr", "end", "length_m", "driven_m",
              "sim_s", *[f"n_{k}" for k in INFRACTIONS]]


# ---- one route ------------------------------------------------------------------------------------


def drive_route(route: Route, driver: Driver, cfg: ClosedLoopConfig, data_cfg) -> RouteResult:
    """Drive `route` with `driver` until it ends; `data_cfg` gives preset, sensors and world."""
    from gfexp.world.sample import SensorConfig, build_features
    from gfexp.world.sim import GOAL_MARGIN_M, World
    from gfexp.world.traffic import DT

    world = World(route.kind, route.seed, world=data_cfg.world or None, max_steps=1)
    world.reset()  # the route's length sets the time budget, the budget the light schedule
    path, s0 = world.route
    length = max(path.length - GOAL_MARGIN_M - s0, 1.0)
    budget = int(math.ceil((cfg.timeout_s + length / cfg.timeout_speed) / DT))
    world = World(route.kind, route.seed, world=data_cfg.world or None, max_steps=budget + cfg.replan_steps)
    record = world.reset()
    sensors = SensorConfig.model_validate(data_cfg.sensors or {})
    log = _expert_log(route, data_cfg, budget) if driver.privileged else None
    state = _Progress(cfg, length)
    while True:
        feats = build_features(record, data_cfg.preset, sensors=sensors, seed=_sensor_seed(route, world))
        view = privileged_view(record, log, world.t) if log is not None else record
        plan = np.asarray(driver.plan(feats, view), np.float64)
        info = world.step(plan, steps=cfg.replan_steps)
        end = state.update(info, world, path)
        if end is None and info.step >= budget:
            end = "timeout"
        if end is not None:
            return state.result(route, end, info.step * DT)
        record = world.snapshot()


class _Progress:
    """Infractions and progress over one route, and the reason it ends."""

    def __init__(self, cfg: ClosedLoopConfig, length: float):
        self.cfg, self.length = cfg, length
        self.counts = {k: 0 for k in INFRACTIONS}
        self.was_off = False
        self.history: list[tuple[int, float]] = [(0, 0.0)]  # (step, progress)
        self.progress = 0.0
        self.tail: tuple[float, int] | None = None  # (route s of the tail, closed-loop step)

    def update(self, info, world, path) -> str | None:
        from gfexp.world.traffic import DT

        self.progress = max(self.progress, info.progress)
        self.history.append((info.step, info.progress))
        self.counts["red_light"] += self._red_lights(world, path, info.step)
        if info.off_road and not self.was_off:  # one infraction per excursion
            self.counts["off_road"] += 1
        self.was_off = info.off_road
        if info.collision:
            self.counts[COLLISION_KIND[info.collision_type]] += 1
            return "collision"
        if self.progress >= self.length:
            return "completed"
        xy = world.ego[None, :2]
        if abs(float(path.lateral(xy, path.project(xy))[0])) > self.cfg.route_deviation_m:
            self.counts["route_deviation"] += 1
            return "route_deviation"
        window = int(round(self.cfg.blocked_s / DT))
        past = [p for s, p in self.history if s <= info.step - window]
        if past and info.progress - past[-1] < self.cfg.blocked_m:
            return "blocked"
        return None

    def _red_lights(self, world, path, step: int) -> int:
        """Stop lines the ego's tail crossed while red since the last call (CARLA's rule: the
        segment 0.8 half-lengths behind the box centre, so stopping a metre past the line is
        no infraction, unlike the world's own front-bumper `StepInfo.red_light`)."""
        from gfexp.data.records import PACIFICA

        tail = float(path.project(world.ego[None, :2])[0]) + PACIFICA.rear_axle_to_center - 0.4 * PACIFICA.length
        prev, prev_step = self.tail if self.tail is not None else (tail, step)
        self.tail = (max(prev, tail), step)
        setup, n = world.setup, 0
        for s_stop, light in setup.expert.stops:
            if prev < s_stop <= tail:  # the step it crossed, interpolated along the interval
                at = prev_step + int(np.ceil((s_stop - prev) / (tail - prev) * (step - prev_step)))
                state = setup.lights[light, min(at + CURRENT_INDEX, setup.lights.shape[1] - 1)]
                n += int(state == LightState.RED)
        return n

    def result(self, route: Route, end: str, sim_s: float) -> RouteResult:
        rc = float(np.clip(self.progress / self.length, 0.0, 1.0)) if end != "completed" else 1.0
        ip = infraction_penalty(self.counts, self.cfg.penalties)
        sr = float(end == "completed" and ip == 1.0)
        return RouteResult(route.name, route.kind, route.ability, route.seed, rc, ip, rc * ip, sr, end,
                           self.length, float(max(self.progress, 0.0)), sim_s, dict(self.counts))


def infraction_penalty(counts: dict[str, int], penalties: Penalties) -> float:
    """The leaderboard's product of one coefficient per infraction."""
    return float(np.prod([getattr(penalties, k) ** n for k, n in counts.items()]))


def _sensor_seed(route: Route, world) -> int:
    """LiDAR noise seed of one frame: new every frame, the same on every run of the route."""
    return (route.seed * 1009 + world.t) & 0x7FFFFFFF


# ---- privileged records ------------------------------------------------------------------------------


def _expert_log(route: Route, data_cfg, budget: int) -> np.ndarray:
    """[n, 9] the open-loop expert's states over the whole time budget (simulation steps)."""
    from gfexp.world.episode import simulate
    from gfexp.world.scenarios import build_setup

    n = CURRENT_INDEX + budget + NUM_STEPS
    setup = build_setup(route.kind, route.seed, samples=1, world=data_cfg.world or None, n_steps=n)
    return simulate(setup, n).ego


def privileged_view(record: SceneRecord, log: np.ndarray, t: int) -> SceneRecord:
    """A copy of the snapshot whose future holds the agents at constant velocity and the expert's
    logged states at the same simulation times (`t` is the snapshot's simulation step)."""
    from copy import copy

    out = copy(record)
    now = CURRENT_INDEX
    horizon = np.arange(1, NUM_STEPS - now) * 0.1  # [H] s
    boxes = record.agent_boxes.copy()
    vel = record.agent_velocity.copy()
    b0, v0 = boxes[:, now], vel[:, now]
    boxes[:, now + 1:] = b0[:, None]
    boxes[:, now + 1:, :2] = b0[:, None, :2] + v0[:, None] * horizon[None, :, None]
    vel[:, now + 1:] = v0[:, None]
    ego = record.ego_log.copy()
    idx = np.minimum(t + np.arange(1, NUM_STEPS - now), len(log) - 1)
    ego[now + 1:] = log[idx]
    out.agent_boxes, out.agent_velocity, out.ego_log = boxes, vel, ego
    return out


# ---- many routes ------------------------------------------------------------------------------------


def drive_routes(routes: list[Route], driver: Driver, cfg: ClosedLoopConfig, data_cfg) -> list[RouteResult]:
    from gfexp.progress import progress

    bar = progress(total=len(routes), desc=f"closed loop ({driver.name})")
    out = []
    for route in routes:
        out.append(drive_route(route, driver, cfg, data_cfg))
        bar.update(1)
    bar.close()
    return out


def aggregate_routes(results: list[RouteResult]) -> dict[str, float]:
    """Flat metrics: ds, rc, ip, sr (means over routes), ability/<name> success rates and their
    mean `ability/mean` (the table's Mean), infractions per km (all and by kind), counts."""
    if not results:
        return {"routes": 0.0}
    out = {k: float(np.mean([getattr(r, k) for r in results])) for k in ("ds", "rc", "ip", "sr")}
    abilities = {}
    for name in ABILITIES:
        mine = [r.sr for r in results if r.ability == name]
        if mine:
            abilities[f"ability/{name}"] = float(np.mean(mine))
    out.update(abilities)
    if abilities:
        out["ability/mean"] = float(np.mean(list(abilities.values())))
    km = sum(r.driven_m for r in results) / 1000.0
    out.update(routes=float(len(results)), km=km, sim_s=float(sum(r.sim_s for r in results)))
    if km > 0:
        total = {k: sum(r.infractions.get(k, 0) for r in results) for k in INFRACTIONS}
        out["infractions_per_km"] = sum(total.values()) / km
        out.update({f"infractions/{k}_per_km": n / km for k, n in total.items()})
    for end in ENDS:
        out[f"end/{end}"] = float(np.mean([r.end == end for r in results]))
    return out


def write_route_results(out_dir, metrics: dict, results: list[RouteResult]) -> None:
    """`metrics.json` and `scenes.csv` (one row per route: the bootstrap reads ds, rc, ip, sr)."""
    from gfexp.eval.commands import write_table

    write_table(out_dir, metrics, ROW_FIELDS, [r.as_row() for r in results])


def run_closed_loop(exp_cfg, driver: Driver, out_dir, *, definition: dict | None = None,
                    extra: dict | None = None) -> dict[str, float]:
    """Drive the config's route set (`eval.closed_loop.routes` on `eval.split`) and write the record."""
    from gfexp.eval import records

    cfg = exp_cfg.eval.closed_loop
    routes = route_set(cfg.routes, split=exp_cfg.eval.split, world_seed=exp_cfg.data.seed)
    results = drive_routes(routes, driver, cfg, exp_cfg.data)
    metrics = {**aggregate_routes(results), **(extra or {})}
    write_route_results(out_dir, metrics, results)
    if definition is not None:
        records.write_definition(out_dir, definition)
    return metrics


# ---- drivers from planners ----------------------------------------------------------------------------


def baseline_driver(planner, name: str, postproc=None) -> Driver:
    """A `BasePlanner` as a driver: batch of one; records only when it declares `uses_records`."""
    from gfexp.data.contract import Features
    from gfexp.eval.planners import check_plans

    def plan(feats, record):
        batch = Features.collate([feats])
        out = check_plans(planner.plan(batch, [record] if planner.uses_records else None), 1, name)
        return _post(out, batch, postproc)[0]

    return Driver(plan, privileged=planner.privileged, name=name)


def model_driver(model, postproc=None, device=None) -> Driver:
    """A trained `models.Planner` (eval mode) as a driver: its trajectory from the Features."""
    import torch

    from gfexp.data.contract import Features

    def plan(feats, record):
        batch = Features.collate([feats])
        with torch.no_grad():
            traj = model(batch.to(device) if device is not None else batch, build_map=False).trajectory
            if postproc is not None:
                traj = postproc(traj, batch.status.to(traj.device))
        return traj.detach().double().cpu().numpy()[0]

    return Driver(plan, privileged=False, name="checkpoint")


def _post(plans: np.ndarray, batch, postproc) -> np.ndarray:
    if postproc is None:
        return plans
    import torch

    return postproc(torch.from_numpy(plans).float(), batch.status).detach().double().cpu().numpy()

"""Scenario kinds: named, seeded generators of episodes, and the scenario mix.

    records = generate_episode("emergency_cut_in", seed=3, samples=2)

Every kind is registered in `gfexp.registry.SCENARIO` and is a function `(rng, cfg, n_steps) ->
episode.Setup`. The ego always starts in the world frame's west, driving east (+x); token 0's t = 0
is simulation step CURRENT_INDEX, and each scenario times its event inside token 0's horizon.
`meta` holds the facts tests and analyses need (steps are record indices of that token):

    free_driving          straight or curved road, traffic both ways     lane_index
    turn_protected        left/right turn, only the ego's arm is green    turn
    turn_unprotected      left turn on a permissive green, 2 oncoming    turn, oncoming_agent
    merge                 the ego's lane tapers into the outer lane      ramp_lane, merged_lane, main_lane
    overtake              broken-down car + cones block the ego's lane   blocker, from_lane, to_lane, change_start_s
    emergency_cut_in      a car from the next lane cuts in close ahead   emergency, brake_step, cut_in_agent
    emergency_pedestrian  a pedestrian steps out between parked cars     emergency, brake_step, pedestrian_agent
    give_way              unsignalised T-junction, main road priority    turn, priority_agent, priority_arrive_step
    traffic_light         straight on; the ego's light is or turns red   light, stop_s, turns_red

Agent ids in meta are `record.agent_ids` values (index + 1).
"""

from __future__ import annotations

import zlib

import numpy as np
from pydantic import Field

from gfexp.configbase import Strict, parse_block
from gfexp.data.records import (
    CURRENT_INDEX,
    NUM_STEPS,
    STEPS_PER_POSE,
    AgentType,
    LightState,
    SceneRecord,
)
from gfexp.errors import UserError
from gfexp.registry import SCENARIO
from gfexp.world.episode import Placer, Setup, cut_records, simulate
from gfexp.world.expert import FRONT_M
from gfexp.world.intersections import Intersection, add_intersection, turn_of
from gfexp.world.map import MapBuilder, RoadSpec, add_merge, add_road, reference_line
from gfexp.world.traffic import DT, Path, lane_change, light_schedule

KINDS = ("free_driving", "turn_protected", "turn_unprotected", "merge", "overtake", "emergency_cut_in",
         "emergency_pedestrian", "give_way", "traffic_light")
MAX_SAMPLES = 16
G, Y, R = LightState.GREEN, LightState.YELLOW, LightState.RED


class WorldConfig(Strict):
    """Knobs of the synthetic world (defaults are this project's choices, not from a dataset)."""

    lane_width: float = Field(3.5, ge=2.8, le=5.0)  # m
    lanes: int = Field(2, ge=1, le=4)  # lanes per direction (overtake and cut-in use at least 2)
    speed_limit: float = Field(12.0, ge=5.0, le=20.0)  # m/s on roads
    traffic_density: float = Field(1.0, ge=0.0, le=4.0)  # vehicles per 100 m of lane
    pedestrian_density: float = Field(1.0, ge=0.0, le=5.0)  # pedestrians per 100 m of walkway
    parked_density: float = Field(1.0, ge=0.0, le=6.0)  # parked cars per 100 m of shoulder
    # cones and barriers per 100 m of shoulder, in every scenario kind. 0 (the default, as before):
    # only free driving and overtake place any, and NAVSIM's filter drops most overtakes, so the
    # map's static-object class had 14 cells in the small train split (issue 8)
    static_density: float = Field(0.0, ge=0.0, le=10.0)
    max_curvature: float = Field(1 / 150, ge=0.0, le=1 / 80)  # 1/m, curved roads
    arm_length: float = Field(160.0, ge=120.0, le=400.0)  # m, roads and intersection arms

    @classmethod
    def parse(cls, data: dict | None, *, file: str | None = None, prefix: str = "world") -> WorldConfig:
        """Validate a mapping; errors name the dotted key, the value and what is allowed."""
        return parse_block(cls, data, key=prefix, file=file)

    def road(self, lanes: int | None = None, shoulder: float = 2.5) -> RoadSpec:
        n = lanes or self.lanes
        return RoadSpec(lanes_forward=n, lanes_backward=n, lane_width=self.lane_width, shoulder=shoulder,
                        speed_limit=self.speed_limit)


# ---- public API -----------------------------------------------------------------------------------


def generate_episode(kind: str, seed: int, *, samples: int = 2, world: WorldConfig | dict | None = None
                     ) -> list[SceneRecord]:
    """Simulate one seeded episode of `kind` and cut `samples` tokens 0.5 s apart."""
    setup = build_setup(kind, seed, samples=samples, world=world)
    return cut_records(setup, simulate(setup, episode_steps(samples)), samples)


def build_setup(kind: str, seed: int, *, samples: int = 2, world: WorldConfig | dict | None = None,
                n_steps: int | None = None) -> Setup:
    """The episode's initial world (used by `generate_episode` and the closed-loop `World`).

    Args:
        n_steps: length of the light schedule (default: what `samples` tokens need).
    """
    fn = SCENARIO.get(kind, key="scenario")
    if not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise UserError("samples per episode out of range", key="samples", value=samples,
                        allowed=[f"1..{MAX_SAMPLES}"])
    cfg = world if isinstance(world, WorldConfig) else WorldConfig.parse(world)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(kind.encode())])
    setup = fn(rng, cfg, n_steps or episode_steps(samples))
    setup.kind, setup.seed = kind, int(seed)
    return setup


def episode_steps(samples: int) -> int:
    return NUM_STEPS + STEPS_PER_POSE * (samples - 1)


def sample_kinds(mix: dict[str, float], n: int, seed: int) -> list[str]:
    """`n` scenario kinds drawn from the weights in `mix` (empty: every kind equally)."""
    names = SCENARIO.names()
    weights = dict(mix) if mix else {k: 1.0 for k in names}
    for k, w in weights.items():
        if k not in names:
            raise UserError("unknown scenario kind", key=f"scenario_mix.{k}", value=k, allowed=names)
        if not np.isfinite(w) or w < 0:
            raise UserError("scenario weight must be >= 0", key=f"scenario_mix.{k}", value=w)
    total = sum(weights.values())
    if total <= 0:
        raise UserError("scenario weights sum to zero", key="scenario_mix", value=dict(mix))
    kinds = sorted(weights)
    p = np.array([weights[k] for k in kinds]) / total
    idx = np.random.default_rng(seed).choice(len(kinds), size=n, p=p)
    return [kinds[i] for i in idx]


T0 = CURRENT_INDEX  # simulation step of token 0's t = 0


# ---- roads ------------------------------------------------------------------------------------------


def _road(rng, cfg: WorldConfig, lanes: int, curved: bool):
    b = MapBuilder()
    k = rng.uniform(-cfg.max_curvature, cfg.max_curvature) if curved else 0.0
    L = cfg.arm_length * 2
    ref = reference_line(np.array([-L / 2, 0.0]), 0.0, [(L * 0.35, 0.0), (L * 0.3, k), (L * 0.35, 0.0)])
    road = add_road(b, ref, cfg.road(lanes))
    return b, road


def _road_traffic(pl: Placer, b: MapBuilder, road, cfg: WorldConfig, ego_lane: int, ego_s: float,
                  ego_v: float, clear_ahead: float = 35.0, clear_behind: float = 30.0) -> None:
    """Streams on every lane of a road, keeping the ego's lane clear around the ego."""
    for lane in road.forward + road.backward:
        path = Path.from_lanes(b, [lane])
        clear = [(ego_s - clear_behind, ego_s + clear_ahead)] if lane == ego_lane else []
        if lane in road.forward and lane != ego_lane:
            clear = [(ego_s - 12.0, ego_s + 15.0)]  # nobody right beside the ego at the start
        pl.stream(path, 0.0, path.length, cfg.speed_limit * 0.9, cfg.traffic_density * 0.8, clear)


def _placer(b: MapBuilder, rng, path: Path, s0: float, v: float) -> Placer:
    """A Placer focused on where the ego is at token 0's t = 0."""
    return Placer(b.build(), rng, focus=path.pose(s0 + v * T0 * DT)[:2])


def _dressing(pl: Placer, b: MapBuilder, cfg: WorldConfig, keep_out=lambda xy: False) -> None:
    objects = pl.shoulder_objects(b.parking, cfg.static_density, keep_out)

    def clear(xy) -> bool:  # parked cars keep 4 m from the cones and barriers
        return keep_out(xy) or any(float(np.hypot(*(xy - o))) < 4.0 for o in objects)

    pl.parked(b.parking, cfg.parked_density, clear)
    pl.walkers(b.sidewalks, cfg.pedestrian_density)


def _ego_start(path: Path, s_event: float, v: float, steps: int) -> float:
    """Rear-axle arc length at step 0 so that, at constant speed v, the ego is at s_event at `steps`."""
    return max(s_event - v * steps * DT, 5.0)


@SCENARIO.register("free_driving")
def free_driving(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """Cruising on a straight or curved multi-lane road with traffic, parked cars and pedestrians."""
    b, road = _road(rng, cfg, cfg.lanes, curved=rng.random() < 0.6)
    i = int(rng.integers(len(road.forward)))
    ego_lane = road.forward[i]
    path = Path.from_lanes(b, [ego_lane])
    v = cfg.speed_limit * rng.uniform(0.7, 0.95)
    s0 = cfg.arm_length * 0.6 + rng.uniform(-10, 20)
    pl = _placer(b, rng, path, s0, v)
    _road_traffic(pl, b, road, cfg, ego_lane, s0 + FRONT_M, v)
    _dressing(pl, b, cfg)
    for _ in range(rng.poisson(1.0)):  # a few cones and barriers on the shoulder
        p = b.parking[int(rng.integers(len(b.parking)))]
        q = p[int(rng.integers(10, len(p) - 10))]
        size = (0.4, 0.4) if rng.random() < 0.6 else (2.0, 0.6)
        if pl._in_focus(q[:2]):
            pl.static([q[0], q[1], q[2], *size])
    lights = np.zeros((0, n_steps), np.int8)
    return pl.setup("free_driving", 0, path, s0, v, lights, {"lane_index": i}, v0=cfg.speed_limit)


@SCENARIO.register("overtake")
def overtake(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """A broken-down car (and cones) blocks the ego's lane; the expert changes lanes around it."""
    n = max(cfg.lanes, 2)
    b, road = _road(rng, cfg, n, curved=False)
    src, dst = road.forward[n - 1], road.forward[n - 2]
    a, c = Path.from_lanes(b, [src]), Path.from_lanes(b, [dst])
    v = cfg.speed_limit * rng.uniform(0.7, 0.9)
    s_change = cfg.arm_length * 0.7
    s0 = _ego_start(a, s_change, v, T0 + int(rng.integers(0, 6)))
    change_len = float(np.clip(v * 3.5, 25.0, 40.0))  # about 3.5 s: smooth yaw, LK off-centre < 2 s
    path = lane_change(a, c, s_change, change_len)
    s_block = s_change + change_len + FRONT_M + rng.uniform(20, 30)
    pl = _placer(b, rng, path, s0, v)
    pb = a.pose(s_block)
    pl.static([pb[0], pb[1], pb[2], 4.6, 1.9], AgentType.VEHICLE)
    for k in range(3):
        pc = a.pose(s_block - 5.0 - 2.5 * k)
        pl.static([pc[0], pc[1], pc[2], 0.4, 0.4])
    # oncoming cars do not pass the ego while it swerves (NAVSIM's TTC, with the ego in two lanes,
    # counts any car its 1 s projection touches, and the tracked swerve overshoots a little)
    t_change = np.array([(s_change - s0) / v, (s_change + change_len - s0) / v + 1.5])
    x_ego = path.pose(s0 + v * np.linspace(*t_change, 8))[:, 0]

    def meets_ego(q: Path):
        return lambda s, speed: bool(np.abs(q.pose(s)[0] - speed * np.linspace(*t_change, 8) - x_ego).min() < 35.0)

    for lane in road.backward:
        q = Path.from_lanes(b, [lane])
        pl.stream(q, 0.0, q.length, cfg.speed_limit * 0.9, cfg.traffic_density * 0.8, keep_out=meets_ego(q))
    q = Path.from_lanes(b, [dst])
    pl.stream(q, s0 + 110, q.length, v, cfg.traffic_density * 0.5)  # target lane: only far ahead
    _dressing(pl, b, cfg)
    meta = {"blocker": len(pl._veh) + len(pl._peds) + 1, "change_start_s": s_change, "from_lane": src,
            "to_lane": dst}
    return pl.setup("overtake", 0, path, s0, v, np.zeros((0, n_steps), np.int8), meta, v0=cfg.speed_limit)


@SCENARIO.register("emergency_cut_in")
def emergency_cut_in(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """A car from the next lane cuts in close ahead of the ego; the expert brakes hard."""
    n = max(cfg.lanes, 2)
    b, road = _road(rng, cfg, n, curved=False)
    i = int(rng.integers(1, n))
    ego_lane, cut_lane = road.forward[i], road.forward[i - 1]
    path = Path.from_lanes(b, [ego_lane])
    other = Path.from_lanes(b, [cut_lane])
    v = cfg.speed_limit * rng.uniform(0.8, 0.95)
    k_cut = T0 + int(rng.integers(2, 8))
    s0 = cfg.arm_length * 0.5
    s_ego_cut = s0 + v * k_cut * DT
    v_cut = v - rng.uniform(2.0, 4.0)
    gap = v * rng.uniform(0.35, 0.65)  # 0.35-0.65 s ahead of the ego's bumper: hard but avoidable
    s_cut = s_ego_cut + FRONT_M + gap + 2.3  # cutter centre when it starts to move over
    cutter = lane_change(other, path, s_cut, max(v_cut, 6.0) * rng.uniform(1.4, 1.9))  # a 1.4-1.9 s swerve
    pl = _placer(b, rng, path, s0, v)
    j = pl.vehicle(cutter, s_cut - v_cut * k_cut * DT, v_cut, announced=False)
    for lane in road.backward:
        q = Path.from_lanes(b, [lane])
        pl.stream(q, 0.0, q.length, cfg.speed_limit * 0.9, cfg.traffic_density * 0.8)
    pl.stream(path, s0 + 90, path.length, v_cut, cfg.traffic_density * 0.5)
    _dressing(pl, b, cfg)
    meta = {"emergency": True, "brake_step": k_cut, "cut_in_agent": j + 1}
    return pl.setup("emergency_cut_in", 0, path, s0, v, np.zeros((0, n_steps), np.int8), meta,
                    v0=cfg.speed_limit)


@SCENARIO.register("emergency_pedestrian")
def emergency_pedestrian(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """A pedestrian steps out from the kerb (between parked cars) in front of the ego."""
    b, road = _road(rng, cfg, cfg.lanes, curved=False)
    ego_lane = road.forward[-1]
    path = Path.from_lanes(b, [ego_lane])
    v = cfg.speed_limit * rng.uniform(0.75, 0.95)
    k_ped = T0 + int(rng.integers(2, 8))
    s0 = cfg.arm_length * 0.5
    s_front = s0 + v * k_ped * DT + FRONT_M
    s_cross = s_front + v * rng.uniform(2.6, 3.1)
    p = path.pose(s_cross)
    nrm = np.array([-np.sin(p[2]), np.cos(p[2])])
    right = road.half_width_right - cfg.lane_width * (len(road.forward) - 0.5)
    width = road.half_width_right + road.half_width_left
    start = p[:2] - nrm * (right + 1.0)
    pts = np.stack([start, start + nrm * (width + 4.0)])
    pl = _placer(b, rng, path, s0, v)
    speed = rng.uniform(1.6, 2.2)
    j = pl.pedestrian(pts, speed=speed, start_step=k_ped, kerb=1.0, waits=False)
    for lane in road.backward:
        q = Path.from_lanes(b, [lane])
        pl.stream(q, 0.0, q.length, cfg.speed_limit * 0.9, cfg.traffic_density * 0.5,
                  clear=[(q.length - s_cross - 60, q.length - s_cross + 30)])
    _dressing(pl, b, cfg, keep_out=lambda xy: bool(np.linalg.norm(xy - start) < 6.0))
    meta = {"emergency": True, "brake_step": k_ped, "pedestrian_agent": len(pl._veh) + j + 1}
    return pl.setup("emergency_pedestrian", 0, path, s0, v, np.zeros((0, n_steps), np.int8), meta,
                    v0=cfg.speed_limit)


@SCENARIO.register("merge")
def merge(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """The ego's lane ends and merges into the main road's outer lane among its traffic."""
    b = MapBuilder()
    taper = 45.0
    ml = add_merge(b, cfg.road(), length_before=cfg.arm_length, length_after=cfg.arm_length, taper=taper)
    path = Path.from_lanes(b, [ml.ramp, ml.after])
    main = Path.from_lanes(b, [ml.before, ml.after])
    v = cfg.speed_limit * rng.uniform(0.7, 0.85)
    s_merge = cfg.arm_length - taper * 0.6
    s0 = _ego_start(path, s_merge, v, T0 + int(rng.integers(5, 25)))
    pl = _placer(b, rng, path, s0, v)
    v_main = cfg.speed_limit * rng.uniform(0.7, 0.85)
    # a platoon on the main lane with a gap timed for the ego: the car ahead of the gap reaches the
    # merge 2.2-3 s before the ego would, the one behind it 2.8-3.6 s after
    t_ego = (s_merge - s0 - FRONT_M) / v
    arrivals = [t_ego - rng.uniform(2.2, 3.0)]
    while arrivals[-1] > -30:
        arrivals.append(arrivals[-1] - rng.uniform(2.5, 4.0))
    arrivals.append(t_ego + rng.uniform(2.8, 3.6))
    while arrivals[-1] < 30:
        arrivals.append(arrivals[-1] + rng.uniform(2.5, 4.0))
    for t in arrivals:
        s = s_merge - v_main * t - 2.3
        if 5.0 < s < main.length - 20:
            pl.vehicle(main, s, v_main)
    road = ml.road
    for lane in road.backward + road.forward[:-1]:
        q = Path.from_lanes(b, [lane])
        pl.stream(q, 0.0, q.length, cfg.speed_limit * 0.9, cfg.traffic_density * 0.6)
    _dressing(pl, b, cfg)
    meta = {"ramp_lane": ml.ramp, "merged_lane": ml.after, "main_lane": ml.before}
    return pl.setup("merge", 0, path, s0, v, np.zeros((0, n_steps), np.int8), meta, v0=cfg.speed_limit)


# ---- intersections -------------------------------------------------------------------------------


def _junction(rng, cfg: WorldConfig, arms, signalised: bool):
    b = MapBuilder()
    it = add_intersection(b, cfg.road(), tuple(arms), arm_length=cfg.arm_length, signalised=signalised)
    return b, it


def _movement_path(b, it: Intersection, src: str, dst: str, k: int = 0) -> Path:
    lin, con, lout = it.connectors[(src, dst)][k]
    return Path.from_lanes(b, [lin, con, lout])


def _cross_traffic(pl: Placer, b, it: Intersection, cfg: WorldConfig, ego_src: str,
                   arms_free: tuple[str, ...] = (), density: float = 1.0, straight_only: bool = True) -> None:
    """Vehicles approaching from the other arms (straight through), starting on their arms."""
    for src in it.arms:
        if src == ego_src or src in arms_free:
            continue
        for (a, dst), cons in it.connectors.items():
            if a != src or (straight_only and turn_of(a, dst) != "straight"):
                continue
            for k in range(len(cons)):
                q = _movement_path(b, it, a, dst, k)
                pl.stream(q, 0.0, cfg.arm_length - 45.0, cfg.speed_limit * 0.8,
                          cfg.traffic_density * 0.5 * density)


def _outgoing_traffic(pl: Placer, b, it: Intersection, cfg: WorldConfig) -> None:
    """Vehicles on the leaving lanes, driving away (context)."""
    for arm in it.arms.values():
        for lane in arm.forward:
            q = Path.from_lanes(b, [lane])
            pl.stream(q, 25.0, q.length, cfg.speed_limit * 0.85, cfg.traffic_density * 0.4)


def _crossers(pl: Placer, it: Intersection, arms: tuple[str, ...], cfg: WorldConfig) -> None:
    """Pedestrians crossing the given arms on their crosswalks; they wait at the kerb for a gap."""
    kerb = cfg.road().walkway / 2
    for a in arms:
        for _ in range(pl.rng.poisson(0.6 * cfg.pedestrian_density)):
            line = it.crossings[a] if pl.rng.random() < 0.5 else it.crossings[a][::-1]
            pl.pedestrian(line, s=pl.rng.uniform(0, kerb * 0.8), speed=pl.rng.uniform(1.1, 1.6),
                          start_step=int(pl.rng.integers(0, 40)), kerb=kerb, waits=True)


def _keep_out_junction(it: Intersection):
    r = it.radius + 12.0
    return lambda xy: bool(np.hypot(*xy) < r)


def _phases(green: tuple[str, ...], arms, it: Intersection, green_s: float) -> list:
    """Cycle: `green` arms green, then yellow, all red, then the remaining arms green/yellow/red."""
    def states(on, state):
        out = [R] * len(it.lights)
        for a in arms:
            if a in on:
                out[it.lights[a]] = state
        return tuple(out)
    rest = tuple(a for a in arms if a not in green)
    return [(green_s, states(green, G)), (3.0, states(green, Y)), (2.0, states((), G)),
            (12.0, states(rest, G)), (3.0, states(rest, Y)), (2.0, states((), G))]


def _turn(rng, cfg, n_steps, kind: str, protected: bool) -> Setup:
    arms = ("east", "north", "west", "south")
    b, it = _junction(rng, cfg, arms, signalised=True)
    turn = "left" if (not protected or rng.random() < 0.5) else "right"
    dst = "north" if turn == "left" else "south"
    path = _movement_path(b, it, "west", dst)
    s_stop = cfg.arm_length - (it.stop_distance - it.radius)
    v = cfg.speed_limit * rng.uniform(0.55, 0.7)
    s0 = _ego_start(path, s_stop - FRONT_M - rng.uniform(0, 8), v, T0)
    green = ("west",) if protected else ("west", "east")
    lights = light_schedule(_phases(green, arms, it, 14.0), len(it.lights), n_steps)
    pl = _placer(b, rng, path, s0, v)
    meta = {"turn": turn}
    if protected:
        _cross_traffic(pl, b, it, cfg, "west")  # all held at red
    else:
        q = _movement_path(b, it, "east", "west", 0)
        s_arrive = q.length / 2 - rng.uniform(0, 6)  # near the centre around t = 0.5 .. 1 s
        v_on = cfg.speed_limit * rng.uniform(0.7, 0.85)
        k = T0 + int(rng.integers(3, 10))
        j = pl.vehicle(q, s_arrive - v_on * k * DT, v_on)
        pl.vehicle(q, s_arrive - v_on * k * DT - v_on * rng.uniform(1.0, 1.4) - 4.5, v_on)  # no gap to slip in
        meta["oncoming_agent"] = j + 1
        _cross_traffic(pl, b, it, cfg, "west", arms_free=("east",))
    _outgoing_traffic(pl, b, it, cfg)
    _dressing(pl, b, cfg, _keep_out_junction(it))
    _crossers(pl, it, tuple(a for a in arms if a not in ("west", dst)), cfg)
    return pl.setup(kind, 0, path, s0, v, lights, meta, v0=cfg.speed_limit)


@SCENARIO.register("turn_protected")
def turn_protected(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """Left or right turn on a protected green (all conflicting arms red)."""
    return _turn(rng, cfg, n_steps, "turn_protected", protected=True)


@SCENARIO.register("turn_unprotected")
def turn_unprotected(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """Left turn on a permissive green: oncoming traffic has priority, the expert waits for a gap."""
    return _turn(rng, cfg, n_steps, "turn_unprotected", protected=False)


@SCENARIO.register("give_way")
def give_way(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """Unsignalised T-junction: the ego leaves the minor arm and gives way to main-road traffic."""
    arms = ("north", "west", "south")
    b, it = _junction(rng, cfg, arms, signalised=False)
    turn = "left" if rng.random() < 0.5 else "right"
    dst = "north" if turn == "left" else "south"
    path = _movement_path(b, it, "west", dst)
    s_entry = cfg.arm_length
    v = cfg.speed_limit * rng.uniform(0.4, 0.55)
    s0 = _ego_start(path, s_entry - FRONT_M - rng.uniform(8, 15), v, T0)
    pl = _placer(b, rng, path, s0, v)
    src = "north"  # southbound traffic crosses (left turn) or joins (right turn) the ego's path
    q = _movement_path(b, it, src, "south", len(it.connectors[(src, "south")]) - 1)
    v_main = cfg.speed_limit * rng.uniform(0.75, 0.9)
    k = T0 + int(rng.integers(4, 12))
    s_arrive = cfg.arm_length - it.radius * 0.0
    j = pl.vehicle(q, s_arrive - v_main * k * DT, v_main)
    other = _movement_path(b, it, "south", "north", 0)
    pl.stream(other, 0.0, cfg.arm_length - 30, v_main, cfg.traffic_density * 0.4)
    _outgoing_traffic(pl, b, it, cfg)
    _dressing(pl, b, cfg, _keep_out_junction(it))
    meta = {"turn": turn, "priority_agent": j + 1, "priority_arrive_step": k}
    return pl.setup("give_way", 0, path, s0, v, np.zeros((0, n_steps), np.int8), meta, v0=cfg.speed_limit)


@SCENARIO.register("traffic_light")
def traffic_light(rng, cfg: WorldConfig, n_steps: int) -> Setup:
    """Straight through a signalised 4-way junction; the ego's light is (or turns) red, it stops."""
    arms = ("east", "north", "west", "south")
    b, it = _junction(rng, cfg, arms, signalised=True)
    path = _movement_path(b, it, "west", "east", int(rng.integers(cfg.lanes)))
    s_stop = cfg.arm_length - (it.stop_distance - it.radius)
    v = cfg.speed_limit * rng.uniform(0.7, 0.9)
    turns_red = rng.random() < 0.5
    lead = rng.uniform(12, 30)  # metres before the stop line at t = 0
    s0 = _ego_start(path, s_stop - FRONT_M - lead, v, T0)
    if turns_red:  # green ends (3 s yellow) while the ego can still stop comfortably
        t_yellow = (T0 * DT) - rng.uniform(0.5, 1.5)
        phases = _phases(("west", "east"), arms, it, 20.0)
        start = 20.0 - t_yellow
    else:
        phases = _phases(("north", "south"), arms, it, 14.0)
        start = rng.uniform(0.0, 4.0)
    lights = light_schedule(phases, len(it.lights), n_steps, start=start)
    pl = _placer(b, rng, path, s0, v)
    _cross_traffic(pl, b, it, cfg, "west", density=1.5)
    _outgoing_traffic(pl, b, it, cfg)
    _dressing(pl, b, cfg, _keep_out_junction(it))
    _crossers(pl, it, ("north", "south", "east"), cfg)
    meta = {"light": it.lights["west"], "stop_s": s_stop, "turns_red": bool(turns_red)}
    return pl.setup("traffic_light", 0, path, s0, v, lights, meta, v0=cfg.speed_limit)


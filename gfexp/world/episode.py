"""One simulated episode: the open-loop expert among traffic, cut into `SceneRecord`s.

A scenario generator (scenarios.py) returns a `Setup` (map, route, expert, traffic, pedestrians,
static objects, light states); `simulate` runs it at 10 Hz and `cut_records` slices the trace into
tokens 0.5 s apart, each with NUM_STEPS states around its own t = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from gfexp.data.contract import COMMANDS
from gfexp.data.records import (
    CURRENT_INDEX,
    NUM_STEPS,
    PACIFICA,
    STEPS_PER_POSE,
    AgentType,
    Ego,
    MapRecord,
    SceneRecord,
    wrap_angle,
)
from gfexp.world.expert import Expert, states_on_path
from gfexp.world.traffic import (
    DS,
    Corridors,
    Discs,
    Path,
    Pedestrians,
    Vehicles,
    box_discs,
    corridor_accel,
)

TRAFFIC_DECIDE_EVERY = 2  # traffic re-plans at 5 Hz and moves at 10 Hz (NAVSIM's occupancy also runs at 5 Hz)
COMMAND_TURN_RAD = 0.5  # route heading change ahead beyond which the command is left / right


@dataclass
class Setup:
    """Everything a scenario places in the world at simulation step 0."""

    kind: str
    seed: int
    map: MapRecord
    route: tuple[int, ...]
    expert: Expert
    vehicles: Vehicles
    pedestrians: Pedestrians
    statics: np.ndarray  # [S, 5] boxes of parked cars and static objects
    static_types: np.ndarray  # [S] AgentType
    lights: np.ndarray  # [L, n_steps] int8
    meta: dict = field(default_factory=dict)  # keys ending in "_step" are simulation steps

    @property
    def num_agents(self) -> int:
        return len(self.vehicles) + len(self.pedestrians) + len(self.statics)

    def agent_types(self) -> np.ndarray:
        return np.concatenate([np.full(len(self.vehicles), AgentType.VEHICLE),
                               np.full(len(self.pedestrians), AgentType.PEDESTRIAN),
                               self.static_types]).astype(np.int64)


@dataclass
class Trace:
    ego: np.ndarray  # [T, EGO_STATE_DIM]
    boxes: np.ndarray  # [A, T, 5]
    velocity: np.ndarray  # [A, T, 2]
    ego_s: np.ndarray  # [T] route arc length of the ego's rear axle


def agent_boxes(setup: Setup) -> tuple[np.ndarray, np.ndarray]:
    """Current boxes [A, 5] and velocities [A, 2] of all non-ego agents (NaN once gone)."""
    boxes = np.concatenate([setup.vehicles.boxes(), setup.pedestrians.boxes(), setup.statics])
    vel = np.concatenate([setup.vehicles.velocity(), setup.pedestrians.velocity(),
                          np.zeros((len(setup.statics), 2))])
    return boxes, vel


def static_discs(setup: Setup) -> Discs:
    """Discs of the static agents that stand on a lane (parked cars on shoulders never block one)."""
    boxes = setup.statics
    if len(boxes):
        lanes = list(setup.map.lanes.values())
        lines = np.array([shapely.LineString(lane.centerline) for lane in lanes])
        d = shapely.distance(shapely.points(boxes[:, :2])[:, None], lines[None])  # [S, lanes]
        on = (d < np.array([lane.width / 2 + 0.6 for lane in lanes])[None]).any(axis=1)
    else:
        on = np.zeros(0, bool)
    d = box_discs(boxes[on], np.zeros((int(on.sum()), 2)))
    d.owner = np.nonzero(on)[0][d.owner] if len(d.owner) else d.owner
    d.centre = boxes[:, :2].copy() if len(boxes) else np.zeros((0, 2))
    return d


def traffic_step(setup: Setup, step: int, ego_discs: Discs, ego_box: np.ndarray, ego_vel: np.ndarray,
                 veh_discs: Discs | None = None, ped_discs: Discs | None = None,
                 static: Discs | None = None) -> None:
    """Advance vehicles and pedestrians by one step; they react to the ego's discs."""
    veh, peds = setup.vehicles, setup.pedestrians
    discs = None
    if veh.deciding:
        static = static if static is not None else static_discs(setup)
        veh_discs = veh_discs if veh_discs is not None else veh.discs()
        ped_discs = ped_discs if ped_discs is not None else peds.discs()
        discs = Discs.concat([veh_discs, ego_discs, ped_discs, static])
    lights = setup.lights[:, min(step, setup.lights.shape[1] - 1)]
    boxes = np.concatenate([veh.boxes(), ego_box])
    vel = np.concatenate([veh.velocity(), ego_vel])
    veh.step(discs, 0, lights)
    live = np.isfinite(boxes[:, 0])
    peds.step(step, boxes[live], vel[live])


def advance(setup: Setup, step: int, static: Discs, vd: Discs | None = None, pd: Discs | None = None) -> None:
    """One 10 Hz step of the open-loop world: the expert decides, then the traffic reacts to it.

    Both decide on the state at the start of the step, so when the traffic re-plans, the expert's
    and the vehicles' corridor checks run as one `corridor_accel` call (`_joint_corridors`).
    """
    ex, veh = setup.expert, setup.vehicles
    lights = setup.lights[:, min(step, setup.lights.shape[1] - 1)]
    if vd is None or pd is None:  # (simulate looks them up with this step's snapshot)
        vd, pd = veh.discs(ex.params.horizons), setup.pedestrians.discs(ex.params.horizons)
    st = ex.state()
    ego_vel = np.array([[ex.v * np.cos(st[Ego.HEADING]), ex.v * np.sin(st[Ego.HEADING])]])
    ego_discs, ego_box = ex.discs((0.5, 1.0)), ex.box()
    joint = _joint_corridors(setup) if veh.deciding and len(veh) else None
    if joint is None:
        ex.step(Discs.concat([vd, pd, static]), lights, veh)
        traffic_step(setup, step, ego_discs, ego_box, ego_vel, vd.head(), pd.head(), static)
        return
    acc = _joint_accel(setup, joint, vd, ego_discs, pd, static)
    nv = len(veh)
    ex.step(None, lights, veh, corridor=float(acc[nv]))
    # traffic_step with the vehicles' corridor accelerations already known
    boxes = np.concatenate([veh.boxes(), ego_box])
    vel = np.concatenate([veh.velocity(), ego_vel])
    veh.step(None, 0, lights, corridor=acc[:nv])
    live = np.isfinite(boxes[:, 0])
    setup.pedestrians.step(step, boxes[live], vel[live])


def _joint_corridors(setup: Setup):
    """(vehicles' corridors, expert's corridors, both in one `Corridors`, per-row s0 and margin), or None
    when the expert's and the traffic's IDM differ in more than s0 and margin (then no batching)."""
    veh, ex = setup.vehicles, setup.expert
    cache = getattr(setup, "_joint", None)
    if cache is not None and cache[0] is veh.corridors and cache[1] is ex.corridors:
        return cache if cache[2] is not None else None
    pv, pe = veh.params, ex.params.idm
    same = all(getattr(pv, k) == getattr(pe, k) for k in ("a_max", "b", "headway", "lookahead"))
    if not same:
        setup._joint = (veh.corridors, ex.corridors, None, None, None)
        return None
    cv, ce = veh.corridors, ex.corridors
    kmax = max(cv.xy.shape[1], ce.xy.shape[1])

    def pad(a, b):  # rows of a then b, each padded with its last sample (never read: indices stop at `last`)
        out = []
        for x in (a, b):
            extra = kmax - x.shape[1]
            out.append(np.concatenate([x, np.repeat(x[:, -1:], extra, axis=1)], axis=1) if extra else x)
        return np.concatenate(out)

    both = Corridors(pad(cv.xy, ce.xy), pad(cv.heading, ce.heading), pad(cv.cap, ce.cap),
                     np.concatenate([cv.last, ce.last]), pad(cv.envelope, ce.envelope))
    nv = len(veh)
    s0 = np.concatenate([np.full(nv, pv.s0), [pe.s0]])
    margin = np.concatenate([np.full(nv, pv.margin), [pe.margin]])
    setup._joint = (cv, ce, both, s0, margin)
    return setup._joint


def _joint_accel(setup: Setup, joint, vd: Discs, ego_discs: Discs, pd: Discs, static: Discs) -> np.ndarray:
    """[N + 1] corridor accelerations of the vehicles (against the current discs of everyone and the
    ego's predictions) and of the expert (against everyone's current and predicted discs but its own)."""
    veh, ex = setup.vehicles, setup.expert
    _, _, both, s0, margin = joint
    nv = len(veh)
    discs = Discs.concat([vd, ego_discs, pd, static])
    # the vehicles see only the current discs of vehicles and pedestrians (their predictions are the expert's)
    n_ego = len(ego_discs.xy)
    predicted = np.zeros(len(discs.xy), bool)
    predicted[vd.n_now:len(vd.xy)] = True
    o = len(vd.xy) + n_ego
    predicted[o + pd.n_now:o + len(pd.xy)] = True
    rows = np.arange(nv + 1)
    is_veh = rows < nv
    centre = ex.s + PACIFICA.rear_axle_to_center
    s = np.concatenate([veh.s, [centre]])
    v = np.concatenate([veh.v, [ex.v]])
    v0 = np.concatenate([veh.v0, [ex.v0]])
    length = np.concatenate([veh.length, [PACIFICA.length]])
    width = np.concatenate([veh.width, [PACIFICA.width]])
    self_owner = rows.copy()  # owner nv is the ego: the expert ignores its own discs
    return corridor_accel(both, rows, s, v, v0, length, width, self_owner, discs, veh.params,
                          s0=s0, margin=margin, ignore=(is_veh, predicted))


def simulate(setup: Setup, n_steps: int) -> Trace:
    """Run the expert and the traffic for n_steps states (step 0 is the setup itself)."""
    ex = setup.expert
    boxes = np.full((setup.num_agents, n_steps, 5), np.nan)
    vel = np.full((setup.num_agents, n_steps, 2), np.nan)
    ego_s, ego_v, ego_a = np.zeros(n_steps), np.zeros(n_steps), np.zeros(n_steps)
    static = static_discs(setup)
    nv, n_moving = len(setup.vehicles), len(setup.vehicles) + len(setup.pedestrians)
    boxes[n_moving:] = setup.statics[:, None]
    vel[n_moving:] = 0.0
    h = ex.params.horizons
    for t in range(n_steps):
        # the discs first: they take this step's snapshot (boxes, velocity) in the same pose look-up
        discs = (setup.vehicles.discs(h), setup.pedestrians.discs(h)) if t < n_steps - 1 else None
        boxes[:nv, t], vel[:nv, t] = setup.vehicles.boxes(), setup.vehicles.velocity()
        boxes[nv:n_moving, t], vel[nv:n_moving, t] = setup.pedestrians.boxes(), setup.pedestrians.velocity()
        ego_s[t], ego_v[t], ego_a[t] = ex.s, ex.v, ex.a
        if discs is not None:
            advance(setup, t, static, *discs)
    ego = states_on_path(ex.path, ego_s, ego_v, ego_a)
    ego[:, Ego.HEADING] = wrap_angle(ego[:, Ego.HEADING])
    boxes[..., 2] = wrap_angle(boxes[..., 2])
    return Trace(ego, boxes, vel, ego_s)


def driving_command(path: Path, s: float, v: float) -> int:
    """COMMANDS index from the route's heading change over the distance driven in the horizon (+10 m)."""
    d = float(np.clip(v * 4.0 + 10.0, 20.0, 60.0))
    h = np.interp([s / DS, (s + d) / DS], np.arange(len(path.heading)), path.heading)
    turn = h[1] - h[0]
    if turn > COMMAND_TURN_RAD:
        return COMMANDS.index("left")
    if turn < -COMMAND_TURN_RAD:
        return COMMANDS.index("right")
    return COMMANDS.index("straight")


def token_of(kind: str, seed: int, i: int) -> str:
    return f"{kind}-{seed:06d}-{i}"


def cut_records(setup: Setup, trace: Trace, samples: int) -> list[SceneRecord]:
    """Slice the trace into `samples` records 0.5 s apart (token i has t = 0 at step 15 + 5 i)."""
    out = []
    types = setup.agent_types()
    ids = np.arange(1, setup.num_agents + 1, dtype=np.int64)
    for i in range(samples):
        a = i * STEPS_PER_POSE
        window = slice(a, a + NUM_STEPS)
        now = a + CURRENT_INDEX
        s_now = float(trace.ego_s[now])
        meta = {k: (v - a if k.endswith("_step") and isinstance(v, int) else v) for k, v in setup.meta.items()}
        out.append(SceneRecord(
            token=token_of(setup.kind, setup.seed, i), scenario=setup.kind, seed=setup.seed, map=setup.map,
            agent_ids=ids, agent_types=types, agent_boxes=np.ascontiguousarray(trace.boxes[:, window]),
            agent_velocity=np.ascontiguousarray(trace.velocity[:, window]),
            light_states=np.ascontiguousarray(setup.lights[:, window]),
            ego_log=np.ascontiguousarray(trace.ego[window]), route=tuple(int(x) for x in setup.route),
            command=driving_command(setup.expert.path, s_now, float(trace.ego[now, Ego.VX])),
            prev_token=token_of(setup.kind, setup.seed, i - 1) if i else None, meta=meta,
        ))
    return out



# ---- placing agents -----------------------------------------------------------------------------


class Placer:
    """Collects the agents a scenario places, then assembles the `Setup`."""

    def __init__(self, m: MapRecord, rng: np.random.Generator, focus: np.ndarray | None = None,
                 radius: float = 150.0):
        """`focus`: where the ego is at t = 0; stream vehicles farther than `radius` are not placed
        (they could not come into sensor range within the episode, and they cost time)."""
        self.map, self.rng, self.focus, self.radius = m, rng, focus, radius
        self._veh: list[tuple[Path, float, float, float, float, float]] = []
        self._peds: list[tuple[Path, float, float, int, float, bool]] = []
        self._statics: list[tuple[np.ndarray, int]] = []
        self._surprise: set[int] = set()

    def vehicle(self, path: Path, s: float, v: float, v0: float | None = None, announced: bool = True) -> int:
        """Add an IDM vehicle at centre arc length s; returns its index among vehicles.

        Args:
            announced: whether the expert may plan with this vehicle's path (give way to it at a
                conflict). False for surprises such as a cut-in, which it must see to react to.
        """
        length, width = self.rng.uniform(4.2, 4.9), self.rng.uniform(1.8, 2.0)
        self._veh.append((path, float(s), float(v), float(v0 if v0 is not None else v), length, width))
        if not announced:
            self._surprise.add(len(self._veh) - 1)
        return len(self._veh) - 1

    def stream(self, path: Path, s_from: float, s_to: float, v: float, per_100m: float,
               clear: list[tuple[float, float]] = (), keep_out=None) -> list[int]:
        """Vehicles along a path at random spacing (at least a safe IDM gap), avoiding `clear` ranges.

        Args:
            keep_out: optional predicate (s, speed) -> bool vetoing a vehicle (e.g. one that would
                meet the ego at the wrong moment).
        """
        out, s = [], s_from + self.rng.uniform(0, 20)
        if per_100m <= 0:
            return out
        while s < min(s_to, path.length - 10):
            speed = v * self.rng.uniform(0.85, 1.0)
            vetoed = keep_out is not None and keep_out(s, speed)
            if not vetoed and not any(a <= s <= b for a, b in clear) and self._in_focus(path.pose(s)[:2]):
                out.append(self.vehicle(path, s, speed))
            s += max(v * 1.6 + 9.0, 100.0 / per_100m * self.rng.uniform(0.6, 1.4))
        return out

    def _in_focus(self, xy: np.ndarray) -> bool:
        return self.focus is None or float(np.hypot(*(xy - self.focus))) < self.radius

    def pedestrian(self, pts: np.ndarray, s: float = 0.0, speed: float = 1.3, start_step: int = 0,
                   kerb: float = np.inf, waits: bool = True) -> int:
        self._peds.append((Path.from_points(pts), float(s), float(speed), int(start_step), float(kerb), waits))
        return len(self._peds) - 1

    def walkers(self, sidewalks: list[np.ndarray], per_100m: float) -> None:
        """Pedestrians strolling along walkway centre lines, either way."""
        for line in sidewalks:
            length = float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())
            ways = None
            for _ in range(self.rng.poisson(per_100m * length / 100.0)):
                ways = ways or (Path.from_points(line), Path.from_points(line[::-1]))
                forward = self.rng.random() < 0.5
                s, speed = self.rng.uniform(0, max(length - 20, 1)), self.rng.uniform(0.9, 1.6)
                if self._in_focus(ways[0 if forward else 1].pose(s)[:2]):
                    self._peds.append((ways[0 if forward else 1], float(s), float(speed), 0, np.inf, True))

    def static(self, box, agent_type: int = AgentType.STATIC) -> None:
        self._statics.append((np.asarray(box, np.float64), int(agent_type)))

    def shoulder_objects(self, lines: list[np.ndarray], per_100m: float, keep_out=lambda xy: False
                         ) -> list[np.ndarray]:
        """Cones (0.4 x 0.4 m, 3 in 5) and barriers (2.0 x 0.6 m) standing along parking lines [K, 3],
        at least 5 m apart; returns the (x, y) of those placed, for parked cars to keep clear of."""
        placed = []
        if per_100m <= 0:
            return placed
        for line in lines:
            s = self.rng.uniform(0, 100.0 / per_100m)
            while s < len(line) - 5:
                p = line[int(s)]
                size = (0.4, 0.4) if self.rng.random() < 0.6 else (2.0, 0.6)
                if not keep_out(p[:2]) and self._in_focus(p[:2]):
                    self.static([p[0], p[1], p[2], *size])
                    placed.append(p[:2].copy())
                s += max(5.0, 100.0 / per_100m * self.rng.uniform(0.5, 1.5))
        return placed

    def parked(self, lines: list[np.ndarray], per_100m: float, keep_out=lambda xy: False) -> None:
        """Parked cars (VEHICLE, standing still) along parking lines [K, 3], at least 7 m apart."""
        if per_100m <= 0:
            return
        for line in lines:
            s = self.rng.uniform(0, 15)
            step = 100.0 / per_100m
            while s < len(line) - 5:
                p = line[int(s)]
                if not keep_out(p[:2]) and self._in_focus(p[:2]):
                    self.static([p[0], p[1], p[2], self.rng.uniform(4.2, 4.8), 1.9], AgentType.VEHICLE)
                s += max(7.0, step * self.rng.uniform(0.5, 1.5))

    def setup(self, kind: str, seed: int, route_path: Path, ego_s: float, ego_v: float, lights: np.ndarray,
              meta: dict, v0: float, conflicts: bool = True) -> Setup:
        from gfexp.world.expert import find_conflicts
        from gfexp.world.traffic import stop_positions

        m = self.map
        paths = [v[0] for v in self._veh]
        vehicles = Vehicles(paths=paths, s=np.array([v[1] for v in self._veh]), v=np.array([v[2] for v in self._veh]),
                            v0=np.array([v[3] for v in self._veh]), length=np.array([v[4] for v in self._veh]),
                            width=np.array([v[5] for v in self._veh]),
                            stops=[stop_positions(p, m.lights, m) for p in paths], decide_every=TRAFFIC_DECIDE_EVERY)
        peds = Pedestrians(paths=[p[0] for p in self._peds], s=np.array([p[1] for p in self._peds]),
                           speed=np.array([p[2] for p in self._peds]),
                           start_step=np.array([p[3] for p in self._peds], np.int64),
                           kerb=np.array([p[4] for p in self._peds]),
                           waits=np.array([p[5] for p in self._peds], bool))
        statics = np.array([b for b, _ in self._statics]).reshape(-1, 5)
        types = np.array([t for _, t in self._statics], np.int64)
        expert = Expert(path=route_path, s=ego_s, v=ego_v, stops=stop_positions(route_path, m.lights, m), v0=v0)
        if conflicts:
            expert.conflicts = [c for c in find_conflicts(route_path, vehicles) if c.j not in self._surprise]
        lanes = [int(x) for x in route_path.lane if x >= 0]
        route = tuple(x for i, x in enumerate(lanes) if i == 0 or x != lanes[i - 1])
        return Setup(kind, seed, m, route, expert, vehicles, peds, statics, types, lights, meta)

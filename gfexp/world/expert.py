"""The expert ego driver: follows its route path with a comfortable, safe speed profile.

Longitudinal decisions, each an IDM acceleration, the minimum taken (traffic.py):
  * corridor leaders, *including agents predicted 0.5 s and 1 s ahead along their paths* (cut-ins
    and pedestrians stepping out are seen before they arrive);
  * stop lines of red lights, and of yellow ones when the stop is comfortable;
  * giving way: for every traffic vehicle whose path crosses or joins the route (a *conflict*),
    the expert holds before the conflict unless it clears the conflict with a time margin;
  * the speed the route's curvature allows ahead.
The result is jerk-limited (NAVSIM comfort bounds, docs/reference.md §3.2) except when a hard stop is
needed. The rear axle stays on the route path (lane changes are smooth blends, `traffic.lane_change`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gfexp.data.records import EGO_STATE_DIM, PACIFICA, Ego, LightState, ego_box
from gfexp.world.traffic import (
    DS,
    DT,
    Corridors,
    Discs,
    IDMParams,
    Path,
    Vehicles,
    box_discs,
    corridor_accel,
    idm,
    must_stop,
)

FRONT_M = PACIFICA.rear_axle_to_center + PACIFICA.length / 2  # rear axle to front bumper
REAR_M = PACIFICA.length / 2 - PACIFICA.rear_axle_to_center  # rear axle to rear bumper


# constant arguments of the expert's own corridor_accel call (read only)
_ROW0, _NO_OWNER = np.zeros(1, np.int64), np.array([-1])
_LENGTH, _WIDTH = np.array([PACIFICA.length]), np.array([PACIFICA.width])


@dataclass(frozen=True)
class ExpertParams:
    # PDM-Closed's IDM (a_max 1.5, headway 1.5 s) with a larger standstill gap and gentler curves
    idm: IDMParams = field(default_factory=lambda: IDMParams(a_max=1.5, b=2.0, headway=1.5, s0=2.5, lat_accel=2.2,
                                                             yaw_rate=0.6, margin=0.5))
    jerk: float = 2.5  # |da/dt| bound in normal driving, m/s^3 (NAVSIM lon-jerk bound 4.13)
    emergency_decel: float = 3.5  # a command below -this may use `emergency_jerk`
    emergency_jerk: float = 30.0
    brake_onset: float = 1.2  # m/s^2: constant-deceleration stops start when this much is needed
    stop_tau: float = 0.6  # s, see `_integrate`: bounds the jerk of the last metre of a stop
    stop_margin: float = 0.5  # front bumper comes to rest this far before a stop line, m
    hold_margin: float = 2.5  # front bumper holds this far before a conflict's edge, m
    arrive_speed: float = 3.5  # m/s: at most this fast at a hold point while yielding
    clear_margin: float = 1.0  # s: reach a hold point this long after the priority vehicle cleared it
    yield_margin: float = 1.5  # s of clearance the expert keeps before a priority vehicle arrives
    merge_headway: float = 1.5  # s behind which a vehicle on the target lane must arrive after the ego
    horizons: tuple[float, ...] = (0.5, 1.0)  # prediction times for corridor checks, s


@dataclass
class Conflict:
    """Where traffic vehicle `j`'s path crosses (or joins) the route."""

    j: int
    s_ego: float  # route arc length of the conflict (rear-axle frame of the route path)
    s_other: float  # vehicle j's arc length of the conflict
    merge: bool  # paths join with similar headings (a merge) instead of crossing


def find_conflicts(route: Path, vehicles: Vehicles, clearance: float = 2.6) -> list[Conflict]:
    """Conflicts between the route and each vehicle path that the vehicle is not already on."""
    out = []
    r = route.xy[::2]
    if len(r) == 0:
        return out
    lo, hi = r.min(axis=0) - (clearance + 1e-6), r.max(axis=0) + (clearance + 1e-6)
    rx, ry = r[:, 0:1], r[:, 1:2]
    c2 = clearance ** 2
    for j, q in enumerate(vehicles.paths):
        qq = q.xy[::2]
        # only samples inside the route's bounding box (grown by the clearance) can be close
        box = (qq[:, 0] > lo[0]) & (qq[:, 0] < hi[0]) & (qq[:, 1] > lo[1]) & (qq[:, 1] < hi[1])
        if not box.any():
            continue
        dx, dy = rx - qq[None, :, 0], ry - qq[None, :, 1]
        close = dx * dx + dy * dy < c2  # == ((r[:, None] - qq[None]) ** 2).sum(-1) < clearance ** 2
        if not close.any():
            continue
        kj = int(vehicles.s[j] / DS / 2)
        if close[:, max(kj - 3, 0): kj + 4].any():  # already on (or beside) the route: a leader/follower
            continue
        ie, iq = np.nonzero(close)
        later = iq >= kj
        if not later.any():
            continue
        ie, iq = ie[later], iq[later]
        first = np.argmin(iq)
        se, sq = ie[first] * 2 * DS, iq[first] * 2 * DS
        dh = np.angle(np.exp(1j * (route.heading[int(se / DS)] - q.heading[int(sq / DS)])))
        out.append(Conflict(j, float(se), float(sq), bool(abs(dh) < 0.5)))
    return out


@dataclass
class Expert:
    """Expert state on its route path: rear-axle arc length s, speed v, acceleration a."""

    path: Path
    s: float
    v: float
    stops: list[tuple[float, int]]  # (stop line arc length, light id) on the route
    conflicts: list[Conflict] = field(default_factory=list)
    params: ExpertParams = field(default_factory=ExpertParams)
    v0: float = 13.9
    a: float = 0.0
    corridors: Corridors = None
    log: list[tuple[float, float, float]] = field(default_factory=list)  # (s, v, a) per step
    _state: tuple | None = None
    _box: tuple | None = None
    _yellow: dict = field(default_factory=dict)  # light id -> stop decision taken when it turned yellow
    _disc_sizes: dict = field(default_factory=dict)  # box_discs cache (the ego's box size never changes)

    def __post_init__(self):
        self.corridors = Corridors.of([self.path], self.params.idm)

    # ---- state -------------------------------------------------------------------------------

    def state(self) -> np.ndarray:
        key = (self.s, self.v, self.a)
        if self._state is None or self._state[0] != key:
            self._state = (key, _state_at(self.path, self.s, self.v, self.a))
        return self._state[1]

    def box(self) -> np.ndarray:
        """[1, 5] ego box now (cached per state)."""
        key = (self.s, self.v, self.a)
        if self._box is None or self._box[0] != key:
            self._box = (key, ego_box(self.state()[None]))
        return self._box[1]

    def discs(self, horizons: tuple[float, ...] = ()) -> Discs:
        """The ego as discs, now and predicted along its path (traffic reacts to where it goes)."""
        st = self.state()
        vel = np.array([[self.v * np.cos(st[2]), self.v * np.sin(st[2])]])
        # box centre ~ the path pose rear_axle_to_center further on (exact on straights)
        centre = self.s + PACIFICA.rear_axle_to_center
        ahead = [np.array([_pose_at(self.path, centre + self.v * float(t))]) for t in horizons]
        return box_discs(self.box(), vel, ahead, self._disc_sizes)

    # ---- decisions ---------------------------------------------------------------------------

    def step(self, discs: Discs | None, lights: np.ndarray, vehicles: Vehicles,
             corridor: float | None = None) -> None:
        """Advance DT given every other agent's discs, this step's light states and the traffic.

        `corridor`: the corridor leaders' IDM acceleration, when the caller computed it (batched
        with the traffic's, episode.advance); `discs` is then unused.
        """
        p = self.params
        front = self.s + FRONT_M
        if corridor is not None:
            acc = float(corridor)
        else:
            centre = self.s + PACIFICA.rear_axle_to_center
            acc = float(corridor_accel(self.corridors, _ROW0, np.array([centre]), np.array([self.v]),
                                       np.array([self.v0]), _LENGTH, _WIDTH, _NO_OWNER, discs, p.idm)[0])
        for s_stop, light in self.stops:
            dist = s_stop - front - p.stop_margin
            if dist > -p.stop_margin and self._must_stop(light, int(lights[light]), dist):
                acc = min(acc, self._stop(dist))
        holds, lead = self._yields(vehicles, lights)
        for hold, t_clear in holds:
            acc = min(acc, self._arrive(hold, t_clear))
        for gap, v_lead in lead:
            acc = min(acc, float(idm(self.v, self.v0, max(gap, 0.1), self.v - v_lead, p.idm)))
        self._integrate(acc)

    def _must_stop(self, light: int, state: int, dist: float) -> bool:
        """Red: stop. Yellow: decided once, when it turns yellow (braking then must not flip to going)."""
        prev = self._yellow.get(light)
        if state != LightState.YELLOW:
            self._yellow.pop(light, None)
            return state == LightState.RED
        if prev is None:
            prev = self._yellow[light] = must_stop(state, self.v, dist, self.params.idm)
        return prev

    def _stop(self, dist: float) -> float:
        """Deceleration to rest in `dist` metres (front bumper), constant once braking starts.

        Braking begins when the constant deceleration v^2 / (2 d) reaches `brake_onset`, so stops at
        lights and hold lines are one smooth ramp (IDM's s*^2/s^2 term brakes late and hard instead).
        """
        p = self.params
        if dist <= 0.05:
            return -p.idm.b_max if self.v > 0.05 else 0.0
        need = self.v * self.v / (2 * dist)
        return -need if need >= p.brake_onset else np.inf

    def _arrive(self, dist: float, t_clear: float) -> float:
        """Acceleration that reaches a hold point `dist` ahead no earlier than `t_clear` seconds.

        The expert rolls up to the conflict as the priority vehicle clears it instead of stopping
        and starting again; when it would have to wait anyway it stops (`_stop`).
        """
        if dist <= 0.05:
            return self._stop(dist)
        a = 2.0 * (dist - self.v * t_clear) / (t_clear * t_clear)
        v_end = self.v + a * t_clear
        if v_end > self.params.arrive_speed and t_clear > 0.5:
            # roll up slowly: arrive at `arrive_speed` (a crossing car just ahead makes IDM brake hard)
            a = min(a, (self.params.arrive_speed ** 2 - self.v ** 2) / (2 * dist))
        if v_end < 0.0:  # would have to stop and wait
            return min(self._stop(dist), 0.0) if self._stop(dist) < np.inf else -self.v * self.v / (2 * dist)
        return a

    def _integrate(self, acc: float) -> None:
        p = self.params
        # crawling needs no hard stop: only a real emergency at speed may brake without jerk limit
        jerk = p.emergency_jerk if (acc < -p.emergency_decel and self.v > 2.0) else p.jerk
        if acc > -p.emergency_decel:  # come to rest gently: v decays with time constant stop_tau
            acc = max(acc, -self.v / p.stop_tau)
        # min(max(.)) is np.clip on floats (same value, NaN and signed zeros included)
        a = float(min(max(acc, self.a - jerk * DT), self.a + jerk * DT))
        a = float(min(max(a, -p.idm.b_max), p.idm.a_max))
        v_new = max(self.v + a * DT, 0.0)
        if v_new < 0.05 and a < 0:
            v_new = 0.0
        self.s += 0.5 * (self.v + v_new) * DT
        self.v, self.a = v_new, (v_new - self.v) / DT
        self.log.append((self.s, self.v, self.a))

    def _yields(self, vehicles: Vehicles, lights: np.ndarray
                ) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
        """Priority vehicles to let through first, and virtual leaders at merges.

        Returns:
            ([(front bumper distance to the hold point, seconds until the vehicle has cleared the
            conflict)], [(gap, speed)] of vehicles that reach a merge point first and so are
            followed as if ahead).
        """
        p, holds, lead, cand = self.params, [], [], []
        front = self.s + FRONT_M
        active = vehicles.active if self.conflicts else None
        for c in self.conflicts:
            j = c.j
            if not active[j]:
                continue
            wj, lj = vehicles.width[j], vehicles.length[j]
            tail = vehicles.s[j] - lj / 2
            if tail > c.s_other + wj:  # it has passed the conflict
                continue
            if any(s < c.s_other and s > vehicles.s[j] and must_stop(lights[light], vehicles.v[j],
                                                                     s - vehicles.s[j] - lj / 2, vehicles.params)
                   for s, light in vehicles.stops[j]):
                continue  # it will stop at its red light before reaching us
            d_ego = c.s_ego - front
            d_j = c.s_other - (vehicles.s[j] + lj / 2)
            if c.merge and d_ego - d_j - lj > 0.0:  # it is ahead once projected onto the route: follow it
                lead.append((d_ego - d_j - lj, float(vehicles.v[j])))
                continue
            hold = d_ego - wj / 2 - p.hold_margin
            if hold < -0.5:  # committed: already past the hold point
                continue
            t_j = max(d_j, 0.0) / max(vehicles.v[j], 0.5)
            t_clear = (c.s_other + wj - tail) / max(vehicles.v[j], 0.5) + p.clear_margin
            cand.append((t_j, t_clear, hold, d_ego, wj, c.merge))
        # decide in arrival order: after letting one vehicle pass, the ego goes no earlier than it
        # clears, so a later vehicle is judged against that time (no go-then-stop flip-flops)
        t_go = 0.0
        for t_j, t_clear, hold, d_ego, wj, merge in sorted(cand):
            if merge:
                arrive = max(_time_to(d_ego, self.v, p.idm.a_max), t_go)
                need = arrive + p.merge_headway
            else:
                clear = wj / 2 + PACIFICA.length + 1.0 + p.hold_margin
                arrive = max(_time_to(hold, self.v, p.idm.a_max), t_go)
                need = arrive + _time_to(clear, min(self.v, 3.0) if t_go > 0 else self.v, p.idm.a_max) + p.yield_margin
            if t_j < need:
                t_go = max(t_go, t_clear)
                holds.append((hold, t_go))
        return holds, lead


def _time_to(d: float, v: float, a: float) -> float:
    """Time to cover d metres from speed v accelerating at a (no speed limit)."""
    d = max(d, 0.0)
    return (-v + np.sqrt(v * v + 2 * a * d)) / a


def _pose_at(path: Path, s: float) -> tuple[float, float, float]:
    """`Path.pose` at one arc length, in scalar arithmetic (the same operations)."""
    u = min(max(s / DS, 0.0), len(path.xy) - 1.0)
    i = min(int(u), len(path.xy) - 2)
    f = u - i
    g = 1 - f
    return (path.xy[i, 0] * g + path.xy[i + 1, 0] * f, path.xy[i, 1] * g + path.xy[i + 1, 1] * f,
            path.heading[i] * g + path.heading[i + 1] * f)


def _state_at(path: Path, s: float, v: float, a: float) -> np.ndarray:
    """`states_on_path` for one state, in scalar arithmetic (it runs every step)."""
    u = min(max(s / DS, 0.0), len(path.xy) - 1.0)
    i = min(int(u), len(path.xy) - 2)
    f = u - i
    x = path.xy[i, 0] * (1 - f) + path.xy[i + 1, 0] * f
    y = path.xy[i, 1] * (1 - f) + path.xy[i + 1, 1] * f
    h = path.heading[i] * (1 - f) + path.heading[i + 1] * f
    k = path.curvature[i] * (1 - f) + path.curvature[i + 1] * f
    return np.array([x, y, h, v, 0.0, a, v * v * k, v * k, np.arctan(PACIFICA.wheel_base * k)])


def states_on_path(path: Path, s: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Ego states [T, EGO_STATE_DIM] with the rear axle at arc lengths s on the path."""
    pose = path.pose(s)
    kappa = np.interp(s / DS, np.arange(len(path.curvature)), path.curvature)
    out = np.zeros((len(s), EGO_STATE_DIM))
    out[:, Ego.X], out[:, Ego.Y], out[:, Ego.HEADING] = pose[:, 0], pose[:, 1], pose[:, 2]
    out[:, Ego.VX], out[:, Ego.AX] = v, a
    out[:, Ego.AY] = v * v * kappa
    out[:, Ego.YAW_RATE] = v * kappa
    out[:, Ego.STEER] = np.arctan(PACIFICA.wheel_base * kappa)
    return out

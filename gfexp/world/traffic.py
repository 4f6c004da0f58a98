"""Traffic: paths along lanes, IDM vehicles, pedestrians, parked cars and static objects, light phases.

Every moving agent follows a `Path` (lane centrelines resampled every `DS` metres) by arc length.
Interaction is geometric, so one rule covers car following, merges, cut-ins and crossings: each
agent is a set of discs (a vehicle three along its length, a pedestrian one), and a vehicle's
*corridor* is its path ahead, `lookahead` metres long, as wide as the vehicle plus a margin. The
nearest disc inside the corridor is a leader for the Intelligent Driver Model

    a = a_max * [1 - (v / v0)^4 - (s*(v, dv) / s)^2],   s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))

(Treiber et al. 2000), taking the minimum over all leaders, stop lines of red lights and the speed
the path's curvature allows ahead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gfexp.data.records import LightState, MapRecord, TrafficLight

DS = 1.0  # path sample spacing, m
DT = 0.1  # simulation step, s
VEHICLE_SIZE = (4.5, 1.9)  # length, width (m)
PEDESTRIAN_SIZE = (0.6, 0.6)


@dataclass(frozen=True)
class IDMParams:
    a_max: float = 1.5  # m/s^2 (PDM-Closed's IDM value)
    b: float = 2.0  # comfortable deceleration, m/s^2
    b_max: float = 8.0  # hardest braking, m/s^2
    s0: float = 2.0  # minimum gap, m
    headway: float = 1.5  # s
    lat_accel: float = 2.5  # lateral acceleration allowed on curves, m/s^2
    yaw_rate: float = 0.7  # yaw rate allowed on curves, rad/s
    margin: float = 0.4  # corridor half width = vehicle half width + margin, m
    lookahead: int = 80  # corridor length in samples (DS each): IDM needs s* ~ 80 m at 14 m/s


# ---- paths ------------------------------------------------------------------------------------


_BOX5 = np.ones(5) / 5


def _gradient(f: np.ndarray) -> np.ndarray:
    """np.gradient(f, axis=0) for unit spacing (the same operations, without its generic set-up)."""
    if len(f) < 3:
        return np.gradient(f, axis=0)
    out = np.empty_like(f)
    out[1:-1] = (f[2:] - f[:-2]) / 2.0
    out[0] = (f[1] - f[0]) / 1.0
    out[-1] = (f[-1] - f[-2]) / 1.0
    return out


@dataclass
class Path:
    """A polyline resampled every DS metres, with heading, curvature and the lane of each sample."""

    xy: np.ndarray  # [K, 2]
    heading: np.ndarray  # [K]
    curvature: np.ndarray  # [K] 1/m
    speed_limit: np.ndarray  # [K] m/s, lane limit
    lane: np.ndarray  # [K] int64 lane id of each sample (-1 off the lane graph)

    @property
    def length(self) -> float:
        return (len(self.xy) - 1) * DS

    @classmethod
    def from_points(cls, pts: np.ndarray, lanes: np.ndarray | None = None,
                    limits: np.ndarray | None = None) -> Path:
        """Resample points [M, 2] (with per-point lane ids and speed limits) every DS metres."""
        pts = np.asarray(pts, np.float64)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-6])
        pts, cum = pts[keep], np.concatenate([[0.0], np.cumsum(seg[keep[1:]])])
        s = np.arange(0.0, cum[-1] + 1e-9, DS)
        xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=1)
        d = _gradient(xy)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        kappa = _gradient(heading) / DS
        kappa = np.convolve(np.concatenate([kappa[:1], kappa[:1], kappa, kappa[-1:], kappa[-1:]]),  # pad "edge"
                            _BOX5, mode="valid")  # joints are kinks
        idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 1)
        lane = (np.asarray(lanes)[keep][idx] if lanes is not None else np.full(len(s), -1)).astype(np.int64)
        lim = np.asarray(limits)[keep][idx] if limits is not None else np.full(len(s), 13.9)
        return cls(xy, heading, kappa, lim.astype(np.float64), lane)

    @classmethod
    def from_lanes(cls, m: MapRecord, lane_ids: tuple[int, ...] | list[int]) -> Path:
        """Concatenated centrelines of consecutive lanes (successors)."""
        pts, lanes, lims = [], [], []
        for i, lid in enumerate(lane_ids):
            c = m.lanes[lid].centerline[(1 if i else 0):]
            pts.append(c)
            lanes.append(np.full(len(c), lid))
            lims.append(np.full(len(c), m.lanes[lid].speed_limit))
        return cls.from_points(np.concatenate(pts), np.concatenate(lanes), np.concatenate(lims))

    def index(self, s) -> np.ndarray:
        return np.clip(np.asarray(s) / DS, 0, len(self.xy) - 1)

    def pose(self, s) -> np.ndarray:
        """Poses [..., 3] at arc lengths s (clamped to the path), linear between samples."""
        u = self.index(s)
        i = np.minimum(u.astype(np.int64), len(self.xy) - 2)
        f = (u - i)[..., None]
        xy = self.xy[i] * (1 - f) + self.xy[i + 1] * f
        h = self.heading[i] * (1 - f[..., 0]) + self.heading[i + 1] * f[..., 0]
        return np.concatenate([xy, h[..., None]], axis=-1)

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Arc length [M] of the nearest path point to each point [M, 2]."""
        xy = np.atleast_2d(xy)
        k = np.argmin(((xy[:, None, :] - self.xy[None]) ** 2).sum(-1), axis=1)
        best_s, best_d = np.zeros(len(xy)), np.full(len(xy), np.inf)
        for k0 in (np.clip(k - 1, 0, len(self.xy) - 2), np.clip(k, 0, len(self.xy) - 2)):
            t = self.xy[k0 + 1] - self.xy[k0]
            f = np.clip(((xy - self.xy[k0]) * t).sum(-1) / np.maximum((t * t).sum(-1), 1e-12), 0.0, 1.0)
            d = ((self.xy[k0] + f[:, None] * t - xy) ** 2).sum(-1)
            better = d < best_d
            best_s, best_d = np.where(better, (k0 + f) * DS, best_s), np.where(better, d, best_d)
        return best_s

    def lateral(self, xy: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Signed lateral offset (left positive) of points [M, 2] from the path at arc lengths s."""
        p = self.pose(s)
        d = np.atleast_2d(xy) - p[..., :2]
        return -np.sin(p[..., 2]) * d[..., 0] + np.cos(p[..., 2]) * d[..., 1]

    def speed_cap(self, p: IDMParams) -> np.ndarray:
        """[K] speed the path allows: lane limit, lateral acceleration and yaw rate on curves."""
        k = np.maximum(np.abs(self.curvature), 1e-6)
        return np.minimum(self.speed_limit, np.minimum(np.sqrt(p.lat_accel / k), p.yaw_rate / k))


def lane_change(a: Path, b: Path, s_start: float, length: float) -> Path:
    """Path that follows `a`, moves to the parallel path `b` over [s_start, s_start + length], then follows b."""
    from gfexp.world.map import smoothstep

    end = int(np.ceil((s_start + length) / DS)) + 1
    ka = a.xy[:end]
    sb = b.project(ka)
    w = smoothstep((np.arange(len(ka)) * DS - s_start) / length)[:, None]
    mixed = (1 - w) * ka + w * b.pose(sb)[:, :2]
    tail = int(np.floor(sb[-1] / DS)) + 1
    pts = np.concatenate([mixed, b.xy[tail:]])
    lanes = np.concatenate([np.where(w[:, 0] < 0.5, a.lane[:end], b.lane[np.round(sb / DS).astype(int)]),
                            b.lane[tail:]])
    lims = np.concatenate([np.minimum(a.speed_limit[:end], b.speed_limit[np.round(sb / DS).astype(int)]),
                           b.speed_limit[tail:]])
    return Path.from_points(pts, lanes, lims)


def stop_positions(path: Path, lights: list[TrafficLight], m: MapRecord) -> list[tuple[float, int]]:
    """(arc length of the stop line, light id) for every light governing a lane on the path."""
    out = []
    on_path = {int(x) for x in np.unique(path.lane)}
    for light in lights:
        if on_path & set(light.lane_ids):
            s = float(path.project(light.stop_line.mean(axis=0, keepdims=True))[0])
            if 0.0 < s < path.length:
                out.append((s, light.id))
    return out


# ---- discs --------------------------------------------------------------------------------------


@dataclass
class Discs:
    """Agents as discs for corridor checks. `owner` indexes the agents' current centres `centre`."""

    xy: np.ndarray  # [D, 2]
    r: np.ndarray  # [D]
    vel: np.ndarray  # [D, 2] world velocity of the owner
    owner: np.ndarray  # [D] int64
    centre: np.ndarray  # [A, 2] current centre of each owner
    n_now: int = 0  # the first n_now discs are the current ones (the rest are predictions)

    def head(self) -> Discs:
        """Only the current discs."""
        n = self.n_now
        return Discs(self.xy[:n], self.r[:n], self.vel[:n], self.owner[:n], self.centre, n)

    @staticmethod
    def concat(parts: list[Discs]) -> Discs:
        shift, out = 0, []
        for p in parts:
            out.append(p.owner + shift)
            shift += len(p.centre)
        cat = lambda name, shape: (np.concatenate([getattr(p, name) for p in parts])
                                   if parts else np.zeros(shape))
        return Discs(cat("xy", (0, 2)), cat("r", (0,)), cat("vel", (0, 2)),
                     np.concatenate(out).astype(np.int64) if parts else np.zeros(0, np.int64),
                     cat("centre", (0, 2)))


def box_discs(boxes: np.ndarray, vel: np.ndarray, future: list[np.ndarray] = (), cache: dict | None = None
              ) -> Discs:
    """Discs of boxes [A, 5] (x, y, heading, length, width) now, plus the same boxes at future poses.

    Args:
        future: list of [A, 3] predicted poses (x, y, heading), one per look-ahead time.
        cache: a fleet's dict for the parts that depend on the box sizes only (offsets, radii,
            owners; read only); the caller keeps it only while the sizes stay the same.
    """
    a = len(boxes)
    if a == 0:
        return Discs(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 2)))
    h = 1 + len(future)
    n = 3 * h
    const = cache.get((a, h)) if cache is not None else None
    if const is None:
        l, w = boxes[:, 3], boxes[:, 4]
        r, o = np.empty((n, a)), np.empty((n, a), np.int64)
        r[:] = w / 2
        o[:] = _arange(a)
        const = (np.maximum(l / 2 - w / 2, 0.0)[:, None], r.reshape(-1), o.reshape(-1))
        for x in const:
            x.flags.writeable = False
        if cache is not None:
            cache[(a, h)] = const
    off, r, o = const
    poses = np.empty((h, a, 3))  # [H, A, 3]
    poses[0] = boxes[:, :3]
    for k, f in enumerate(future):
        poses[k + 1] = f
    heading = poses[..., 2]
    d = np.empty((h, 1, a, 2))  # off * (cos, sin) of each pose
    d[:, 0, :, 0] = np.cos(heading)
    d[:, 0, :, 1] = np.sin(heading)
    d *= off
    xy = poses[:, None, :, :2] + _REAR_CENTRE_FRONT * d  # [H, 3, A, 2]: rear, centre, front
    v = np.empty((n, a, 2))
    v[:] = vel
    return Discs(xy.reshape(-1, 2), r, v.reshape(-1, 2), o, boxes[:, :2].copy(), 3 * a)


_REAR_CENTRE_FRONT = np.array([-1.0, 0.0, 1.0])[None, :, None, None]


# ---- IDM over corridors ---------------------------------------------------------------------------


def idm(v, v0, gap, dv, p: IDMParams):
    """IDM acceleration (broadcasting): speed v, desired speed v0, gap m, approach rate dv = v - v_lead."""
    s_star = p.s0 + np.maximum(0.0, v * p.headway + v * dv / (2 * np.sqrt(p.a_max * p.b)))
    return p.a_max * (1 - (v / np.maximum(v0, 0.1)) ** 4 - (s_star / np.maximum(gap, 0.1)) ** 2)


def idm_interaction(v, gap, dv, p: IDMParams):
    """The leader term of IDM, -a_max (s*/s)^2 (the free-road term is added separately)."""
    s_star = p.s0 + np.maximum(0.0, v * p.headway + v * dv / (2 * np.sqrt(p.a_max * p.b)))
    return -p.a_max * (s_star / np.maximum(gap, 0.1)) ** 2


@dataclass
class Corridors:
    """Padded paths of N vehicles, for vectorised corridor look-ups."""

    xy: np.ndarray  # [N, Kmax, 2]
    heading: np.ndarray  # [N, Kmax]
    cap: np.ndarray  # [N, Kmax] speed cap
    last: np.ndarray  # [N] index of the last sample
    envelope: np.ndarray  # [N, Kmax] highest speed from which every cap ahead is reachable braking at b
    _flat: tuple | None = None  # flat x, y, heading, last - 1, row offsets (built on first use)

    @classmethod
    def of(cls, paths: list[Path], p: IDMParams) -> Corridors:
        n, kmax = len(paths), max((len(q.xy) for q in paths), default=1)
        xy, h, cap = np.zeros((n, kmax, 2)), np.zeros((n, kmax)), np.zeros((n, kmax))
        for i, q in enumerate(paths):
            k = len(q.xy)
            xy[i, :k], h[i, :k], cap[i, :k] = q.xy, q.heading, q.speed_cap(p)
            xy[i, k:], h[i, k:], cap[i, k:] = q.xy[-1], q.heading[-1], cap[i, k - 1]  # drive off the end
        # envelope[k]^2 = min_{j >= k} cap[j]^2 + 2 b (j - k) DS: a suffix minimum, one pass per path
        j = 2 * p.b * DS * np.arange(kmax)
        suffix = np.minimum.accumulate((cap ** 2 + j)[:, ::-1], axis=1)[:, ::-1]
        env = np.sqrt(np.maximum(suffix - j, 0.0))
        return cls(xy, h, cap, np.array([len(q.xy) - 1 for q in paths], np.int64), env)

    def poses(self, s: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Poses [M, 3] at arc lengths s [M] on paths `rows` [M] (default: path i for s[i])."""
        if self._flat is None:
            k = self.xy.shape[1]
            self._flat = (self.xy[..., 0].reshape(-1), self.xy[..., 1].reshape(-1), self.heading.reshape(-1),
                          np.maximum(self.last - 1, 0), np.arange(len(self.last), dtype=np.int64) * k)
        fx, fy, fh, last1, row0 = self._flat
        if rows is None:
            last, top, base = self.last[:len(s)], last1[:len(s)], row0[:len(s)]
        else:
            last, top, base = self.last[rows], last1[rows], row0[rows]
        u = np.minimum(np.maximum(s / DS, 0.0), last)
        i = np.minimum(u.astype(np.int64), top)
        f = np.minimum(u - i, 1.0)
        j = np.minimum(i + 1, last)
        g = 1.0 - f
        i += base
        j += base
        out = np.empty((len(s), 3))
        out[:, 0] = fx[i] * g + fx[j] * f
        out[:, 1] = fy[i] * g + fy[j] * f
        out[:, 2] = fh[i] * g + fh[j] * f
        return out

    def futures(self, s: np.ndarray, v: np.ndarray, horizons: tuple[float, ...]) -> list[np.ndarray]:
        """Poses [N, 3] per horizon at constant speed along the paths, in one look-up."""
        n = len(s)
        if not horizons or n == 0:
            return [np.zeros((n, 3)) for _ in horizons]
        ss = np.concatenate([s + v * t for t in horizons])
        p = self.poses(ss, np.tile(np.arange(n), len(horizons)))
        return [p[k * n:(k + 1) * n] for k in range(len(horizons))]


def corridor_accel(c: Corridors, rows: np.ndarray, s: np.ndarray, v: np.ndarray, v0: np.ndarray,
                   length: np.ndarray, width: np.ndarray, self_owner: np.ndarray, discs: Discs,
                   p: IDMParams, s0: np.ndarray | None = None, margin: np.ndarray | None = None,
                   ignore: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """IDM acceleration [n] of vehicles `rows` of `c` against every disc in their corridor.

    Args:
        rows: [n] which corridors; s, v, v0, length, width: [n] centre arc length, speed, desired
            speed, box size; self_owner: [n] the vehicle's own owner index in `discs` (-1 if none).
        s0, margin: optional [n] per-row overrides of p.s0 and p.margin (several drivers in one call).
        ignore: optional (row mask [n], disc mask [D]): those rows do not see those discs.
    """
    n, K = len(rows), p.lookahead
    s0 = p.s0 if s0 is None else s0
    base = np.floor(s / DS).astype(np.int64)
    last = c.last[rows]
    # desired speed: every cap ahead of the front bumper (curves) reachable braking at b
    front = np.minimum(base + np.ceil(length / 2 / DS).astype(np.int64), last)
    v_des = np.minimum(v0, c.envelope[rows, front])
    # free road never brakes harder than b: idm(v, v_des, inf, 0, p), whose gap term is 0 for finite v
    acc = np.maximum(p.a_max * (1 - (v / np.maximum(v_des, 0.1)) ** 4), -p.b)
    if len(discs.xy) == 0:
        return acc
    pose = c.poses(s, rows)
    px, py = pose[:, 0:1], pose[:, 1:2]
    # agents beyond what IDM needs to see (its desired gap s* at this speed, and some) are ignored
    reach_m = (np.minimum(K * DS, s0 + 2.0 * p.headway * v + v * v / np.sqrt(p.a_max * p.b) + 15.0)
               + length / 2 + 3.0)[:, None]
    dx, dy = discs.xy[None, :, 0] - px, discs.xy[None, :, 1] - py  # [n, D]
    near = dx * dx + dy * dy < reach_m * reach_m
    # only agents whose centre is ahead of mine lead (one beside and behind is a follower)
    cx, cy = discs.centre[None, :, 0] - px, discs.centre[None, :, 1] - py  # [n, A]
    rel = cx * np.cos(pose[:, 2:3]) + cy * np.sin(pose[:, 2:3])
    near &= np.take(rel, discs.owner, axis=1) > 0.0
    near &= discs.owner[None] != self_owner[:, None]
    if ignore is not None:
        near[ignore[0][:, None] & ignore[1][None]] = False
    ii, dd = np.nonzero(near)
    if len(ii) == 0:
        return acc
    bi = base[ii]
    idx = np.minimum(bi[:, None] + _arange(K), last[ii][:, None])  # [P, K]
    fx, fy, _, _, row0 = c._flat  # built by c.poses above
    flat = idx + row0[rows[ii]][:, None]
    lim = width[ii] / 2 + (p.margin if margin is None else margin[ii]) + discs.r[dd]
    qx, qy = discs.xy[dd, 0], discs.xy[dd, 1]
    ex, ey = fx[flat] - qx[:, None], fy[flat] - qy[:, None]  # corridor samples relative to the disc
    inside = ex * ex + ey * ey < (lim * lim)[:, None]
    hit = inside.any(axis=1)
    if not hit.all():
        ii, dd, inside, idx, bi, flat, qx, qy = (x[hit] for x in (ii, dd, inside, idx, bi, flat, qx, qy))
    if len(ii) == 0:
        return acc
    k = inside.argmax(axis=1)
    m = np.arange(len(ii))
    ik = idx[m, k]
    hd = c.heading[rows[ii], ik]
    # along-path position of the disc centre (the first sample inside is up to `lim` before it)
    fk = flat[m, k]
    ch, sh = np.cos(hd), np.sin(hd)
    ahead = (ik - bi) * DS - (s[ii] - bi * DS)  # metres ahead of the centre
    along = ahead + (qx - fx[fk]) * ch + (qy - fy[fk]) * sh
    gap = along - length[ii] / 2 - discs.r[dd]
    v_lead = np.maximum(discs.vel[dd, 0] * ch + discs.vel[dd, 1] * sh, 0.0)
    # free-road term (already clamped in acc) plus the worst leader's interaction term
    worst = np.zeros(n)
    vi = v[ii]
    s_star = (s0 if np.isscalar(s0) else s0[ii]) + np.maximum(
        0.0, vi * p.headway + vi * (vi - v_lead) / (2 * np.sqrt(p.a_max * p.b)))
    np.minimum.at(worst, ii, -p.a_max * (s_star / np.maximum(gap, 0.1)) ** 2)  # idm_interaction
    return acc + worst


_ARANGE = {80: np.arange(80)}


def _arange(n: int) -> np.ndarray:
    """np.arange(n), cached (read-only use)."""
    a = _ARANGE.get(n)
    if a is None:
        a = _ARANGE[n] = np.arange(n)
    return a


def stop_accel(v, v0, dist, p: IDMParams):
    """IDM acceleration towards a standing obstacle `dist` metres ahead of the front bumper."""
    return idm(v, v0, dist, v, p)


# ---- traffic vehicles -------------------------------------------------------------------------------


class _Movers:
    """What vehicles and pedestrians share: agents at arc lengths `s` with speeds `v` along their
    `corridors`, whose poses, boxes and velocities are computed once per step (`_snapshot`)."""

    def __len__(self) -> int:
        return len(self.s)

    def poses(self, ahead_s: float = 0.0) -> np.ndarray:
        """[N, 3] centre poses, optionally `ahead_s` seconds ahead at constant speed along the path."""
        if ahead_s == 0.0:
            return self._snapshot()[0].copy()
        return self.corridors.poses(self.s + self.v * ahead_s) if len(self) else np.zeros((0, 3))

    def _box_size(self):
        """(length, width), [N, 2] or one pair for all."""
        raise NotImplementedError

    def _snapshot(self, p: np.ndarray | None = None):
        """(poses, boxes, velocity) of the current step, computed once per step (`p`: the poses at
        self.s when the caller looked them up already)."""
        if self._snap is None or self._snap[0] is not self.s:
            if p is None:
                p = self.corridors.poses(self.s) if len(self) else np.zeros((0, 3))
            p[~self.active] = np.nan
            boxes = np.empty((len(p), 5))
            boxes[:, :3] = p
            boxes[:, 3:] = self._box_size()
            self._snap = (self.s, p, boxes, _velocity(self.v, p))
        return self._snap[1:]

    def boxes(self) -> np.ndarray:
        """[N, 5] centre boxes; NaN once inactive (NaN never tests as near, so gone agents are ignored)."""
        return self._snapshot()[1]

    def velocity(self) -> np.ndarray:
        return self._snapshot()[2]


@dataclass
class Vehicles(_Movers):
    """IDM vehicles following fixed paths. Arrays are [N]."""

    paths: list[Path]
    s: np.ndarray  # centre arc length
    v: np.ndarray
    v0: np.ndarray  # desired speed (m/s), capped by the path
    length: np.ndarray
    width: np.ndarray
    stops: list[list[tuple[float, int]]]  # per vehicle: (stop line arc length, light id)
    params: IDMParams = field(default_factory=IDMParams)
    a: np.ndarray = None  # last acceleration
    decide_every: int = 1  # steps between IDM decisions (1: every step)
    corridors: Corridors = None
    _snap: tuple | None = None
    _sizes: tuple | None = None  # (length, width, box_discs cache)
    _tick: int = 0
    _cmd: np.ndarray = None

    def __post_init__(self):
        self.a = np.zeros(len(self.s)) if self.a is None else self.a
        self.corridors = Corridors.of(self.paths, self.params)
        flat = [(i, s, light) for i, st in enumerate(self.stops) for s, light in st]
        self._stop_owner = np.array([f[0] for f in flat], np.int64)
        self._stop_s = np.array([f[1] for f in flat], np.float64)
        self._stop_light = np.array([f[2] for f in flat], np.int64)

    @property
    def active(self) -> np.ndarray:
        """False once a vehicle reaches the end of its path (it has left the map)."""
        return self.s < self.corridors.last * DS - self.length / 2

    def _box_size(self) -> np.ndarray:
        return np.stack([self.length, self.width], -1)

    def discs(self, horizons: tuple[float, ...] = ()) -> Discs:
        fut = _now_and_futures(self, np.arange(len(self)), horizons)
        if self._sizes is None or self._sizes[0] is not self.length or self._sizes[1] is not self.width:
            self._sizes = (self.length, self.width, {})
        return box_discs(self.boxes(), self.velocity(), fut, self._sizes[2])

    def step(self, discs: Discs | None, own_offset: int, lights: np.ndarray,
             corridor: np.ndarray | None = None) -> None:
        """Advance DT. `discs` holds every agent; this fleet's owners start at `own_offset`.

        Pass discs=None when `deciding` is False: the last acceleration command is kept.
        `corridor`: the [N] `corridor_accel` result, when the caller computed it (discs unused then).
        """
        n = len(self)
        if n == 0:
            return
        rows = np.arange(n)
        self._tick += 1
        if discs is None and corridor is None:  # between decisions: keep the last command (5 Hz decisions, 10 Hz motion)
            self._integrate(self._cmd)
            return
        if corridor is not None:
            acc = np.array(corridor, np.float64)
        else:
            acc = corridor_accel(self.corridors, rows, self.s, self.v, self.v0, self.length, self.width,
                                 rows + own_offset, discs, self.params)
        if len(self._stop_owner):
            o = self._stop_owner
            dist = self._stop_s - (self.s[o] + self.length[o] / 2)
            halt = (dist > 0.0) & must_stop_many(lights[self._stop_light], self.v[o], dist, self.params)
            if halt.any():
                o, d = o[halt], dist[halt]
                np.minimum.at(acc, o, stop_accel(self.v[o], self.v0[o], np.maximum(d, 0.1), self.params))
        self._cmd = np.clip(acc, -self.params.b_max, self.params.a_max)
        self._integrate(self._cmd)

    @property
    def deciding(self) -> bool:
        """Whether the next `step` re-plans (it then needs the discs; otherwise pass None)."""
        return self._tick % self.decide_every == 0

    def _integrate(self, acc: np.ndarray) -> None:
        v_new = np.maximum(self.v + acc * DT, 0.0)
        self.s = self.s + 0.5 * (self.v + v_new) * DT
        self.a, self.v = (v_new - self.v) / DT, v_new


def _velocity(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    """[N, 2] world velocity of speeds v along headings p[:, 2]."""
    out = np.empty((len(p), 2))
    out[:, 0] = np.cos(p[:, 2])
    out[:, 1] = np.sin(p[:, 2])
    out *= v[:, None]
    return out


def _now_and_futures(agents, rows: np.ndarray, horizons: tuple[float, ...]) -> list[np.ndarray]:
    """Poses [len(rows), 3] of `rows` per horizon at constant speed along the paths (as
    `Corridors.futures`); the current poses of all agents are looked up in the same call when
    `agents`' snapshot of this step is not taken yet."""
    c, s, v, n = agents.corridors, agents.s, agents.v, len(agents)
    fresh = agents._snap is None or agents._snap[0] is not s
    if n == 0 or (not fresh and (not horizons or len(rows) == 0)):
        return [np.zeros((len(rows), 3)) for _ in horizons]
    sr, vr = s[rows], v[rows]
    parts, which = [s] if fresh else [], [_arange(n)] if fresh else []
    for t in horizons:
        parts.append(sr + vr * t)
        which.append(rows)
    p = c.poses(np.concatenate(parts), np.concatenate(which))
    m = n if fresh else 0
    if fresh:
        agents._snapshot(p[:n])
    k = len(rows)
    return [p[m + i * k: m + (i + 1) * k] for i in range(len(horizons))]


def must_stop_many(state: np.ndarray, v: np.ndarray, dist: np.ndarray, p: IDMParams) -> np.ndarray:
    """Vectorised `must_stop`."""
    yellow_ok = (dist > 0) & (v * v / (2 * np.maximum(dist, 0.1)) < p.b * 1.5)
    return (state == LightState.RED) | ((state == LightState.YELLOW) & yellow_ok)


def must_stop(state: int, v: float, dist: float, p: IDMParams) -> bool:
    """Red: stop. Yellow: stop only if it can be done at the comfortable deceleration."""
    if state == LightState.RED:
        return True
    if state == LightState.YELLOW:
        return dist > 0 and v * v / (2 * max(dist, 0.1)) < p.b * 1.5
    return False


# ---- pedestrians ------------------------------------------------------------------------------------


@dataclass
class Pedestrians(_Movers):
    """Pedestrians walking along paths; those that cross a road wait at the kerb for a gap."""

    paths: list[Path]
    s: np.ndarray
    speed: np.ndarray  # walking speed, m/s
    start_step: np.ndarray  # [N] int: standing still before this step
    kerb: np.ndarray  # [N] arc length where the path enters the road (inf: never)
    waits: np.ndarray  # [N] bool: look for a gap before stepping onto the road
    v: np.ndarray = None
    corridors: Corridors = None
    _snap: tuple | None = None
    _crossers: tuple | None = None  # (kerb, indices of the pedestrians with a finite kerb, box_discs cache)

    def __post_init__(self):
        self.v = np.zeros(len(self.s)) if self.v is None else self.v
        self.corridors = Corridors.of(self.paths, IDMParams())

    @property
    def active(self) -> np.ndarray:
        return self.s < self.corridors.last * DS

    def _box_size(self):
        return PEDESTRIAN_SIZE

    def discs(self, horizons: tuple[float, ...] = ()) -> Discs:
        """Discs of the pedestrians that may enter a road (walkway strollers never reach a corridor)."""
        if self._crossers is None or self._crossers[0] is not self.kerb:
            self._crossers = (self.kerb, np.nonzero(np.isfinite(self.kerb))[0], {})
        keep = self._crossers[1]
        fut = _now_and_futures(self, keep, horizons)
        d = box_discs(self.boxes()[keep], self.velocity()[keep], fut, self._crossers[2])  # sizes: PEDESTRIAN_SIZE
        d.owner = keep[d.owner] if len(d.owner) else d.owner
        d.centre = self.boxes()[:, :2].copy()
        return d

    def step(self, step: int, vehicle_boxes: np.ndarray, vehicle_vel: np.ndarray) -> None:
        """Advance DT; stop for vehicles just ahead, wait at the kerb while a vehicle approaches."""
        if len(self) == 0:
            return
        go = step >= self.start_step
        cross = np.nonzero(np.isfinite(self.kerb) & go)[0]  # strollers never meet vehicles
        if len(cross) and len(vehicle_boxes):
            go[cross] = self._may_walk(cross, vehicle_boxes, vehicle_vel)
        self.v = np.where(go & self.active, self.speed, 0.0)
        self.s = self.s + self.v * DT

    def _may_walk(self, rows: np.ndarray, boxes: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """[len(rows)] bool: no vehicle just ahead, and (if waiting at the kerb) none approaching."""
        s = self.s[rows]
        ahead = self.corridors.poses(s + 1.0, rows)[:, :2]
        d = np.linalg.norm(ahead[:, None] - boxes[None, :, :2], axis=-1)
        ok = ~(d < (boxes[None, :, 3] / 2 + 0.6)).any(axis=1)
        at_kerb = self.waits[rows] & (s < self.kerb[rows]) & (s + self.speed[rows] * 0.5 >= self.kerb[rows])
        if at_kerb.any():
            kerb_xy = self.corridors.poses(np.minimum(self.kerb[rows], self.corridors.last[rows] * DS), rows)[:, :2]
            rel = kerb_xy[:, None] - boxes[None, :, :2]  # [P, V, 2]
            dist = np.linalg.norm(rel, axis=-1)
            speed = np.linalg.norm(vel, axis=-1)[None]
            closing = (rel * vel[None]).sum(-1) > 0
            threat = (dist < 10.0) | (closing & (dist < 10.0 + 4.0 * speed))
            ok &= ~(at_kerb & threat.any(axis=1))
        return ok


# ---- static agents and lights ---------------------------------------------------------------------


def light_schedule(phases: list[tuple[float, tuple[int, ...]]], n_lights: int, n_steps: int,
                   start: float = 0.0) -> np.ndarray:
    """Light states [L, n_steps] int8 from a repeating cycle of phases.

    Args:
        phases: (duration s, state per light) in cycle order.
        start: seconds into the cycle at step 0.
    """
    if n_lights == 0:
        return np.zeros((0, n_steps), np.int8)
    durations = np.array([d for d, _ in phases])
    states = np.array([s for _, s in phases], np.int8)  # [P, L]
    t = (start + np.arange(n_steps) * DT) % durations.sum()
    which = np.searchsorted(np.cumsum(durations), t, side="right")
    return states[np.minimum(which, len(phases) - 1)].T.copy()

"""PDMS (NAVSIM v1.1) and EPDMS (NAVSIM v2) on gfexp scene records, with every sub-metric.

Per scene, three kinds of 8-pose plans are simulated in one batched LQR + kinematic-bicycle call
(`gfexp.world.control.simulate_plan`, 10 Hz over 4 s, 41 states): row 0 the planner's plan, row 1
the human (expert) log sampled at 0.5 s (for the false-positive filter), rows 2.. the 15
PDM-Closed proposals (`reference.py`). Then, on every row at once:

    NC   no at-fault collision {0, 0.5, 1}           collision.py
    DAC  every corner on the drivable area {0, 1}
    DDC  against-traffic progress in a 1 s window {0, 0.5, 1}
    TLC  no red-light zone entered {0, 1}
    TTC  constant-velocity forward projection {0, 1}   collision.py
    EP   route progress / the best of (reference, planner) [0, 1]
    C    six comfort bounds over the simulation (v1.1)   comfort.py
    LK   off the centreline > 0.5 m for 20 steps outside intersections -> 0
    HC   comfort bounds over logged past + simulation
    EC   two-frame comfort against the plan of 0.5 s earlier (1 when that frame is absent)

    PDMS  = NC DAC (5 TTC + 5 EP_v1.1 + 2 C) / 12
    EPDMS = NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16   (human filter applied)

Simplifications against NAVSIM (each a consequence of our map model or of speed):
- occupancy is tested at every 0.1 s step against the logged boxes (NAVSIM: every 2nd step);
- "multiple lanes" means corners in two lanes not chained by successor/predecessor, intersection
  connectors excluded; "on route" means the route lanes and their same-direction neighbours;
- LK measures the centre's distance to the nearest on-route lane centreline (off-route = inf);
- the red-light object is the first `red_light_zone_m` of a governed connector (see config);
- the reference is the best of the 15 proposals by PDMS v1.1 computed among the proposals; EP
  then normalises by max(reference, planner) as NAVSIM's two-proposal batch does;
- EC is scored only where the previous token (record.prev_token) was scored in the same call,
  else EC = 1 (NAVSIM one-stage has the same dependency on its adjacency mapping).
Sub-metric columns of a row are the honest (unfiltered) values; `filtered` names the ones the
human filter overrode, and `epdms` uses the filtered values when the filter is on.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Sequence

import numpy as np

from gfexp.errors import UserError
from gfexp.eval import collision, comfort
from gfexp.eval.config import ReferenceConfig, ScorerConfig
from gfexp.eval.geometry import SceneGeometry, build_geometry, ego_areas, path_progress, red_light_violation
from gfexp.eval.reference import reference_proposals
from gfexp.progress import progress
from gfexp.world import control
from gfexp.data.records import CURRENT_INDEX, STEPS_PER_POSE, SceneRecord, poses_world_to_ego

NUM_POSES = 8
AGENT, HUMAN, FIRST_PROPOSAL = 0, 1, 2
EPDMS_MULTIPLIERS = ("nc", "dac", "ddc", "tlc")
# Sub-metrics the human filter may override. EC is not among them: NAVSIM's `compute_final_scores`
# (navsim/planning/script/run_pdm_score.py) adds two-frame extended comfort after the filter, so a
# human failing EC never excuses the agent (docs/reference.md §3).
FILTERED = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")


@dataclass
class ScoreRow:
    """One scene's scores (sub-metrics unfiltered; `epdms` after the human filter if on)."""

    token: str
    scenario: str
    nc: float
    dac: float
    ddc: float
    tlc: float
    ttc: float
    ep: float  # v2 rule
    ep_pdms: float  # v1.1 rule
    c: float
    lk: float
    hc: float
    ec: float
    progress: float  # m along the route (raw)
    pdms: float
    epdms: float
    human_epdms: float  # the logged human's own EPDMS, unfiltered (sanity)
    has_prev: bool
    filtered: str  # ';'-joined sub-metrics overridden by the human filter

    def as_dict(self) -> dict:
        return asdict(self)


SUBMETRICS = ("nc", "dac", "ddc", "tlc", "ttc", "ep", "ep_pdms", "c", "lk", "hc", "ec")
ROW_FIELDS = tuple(f.name for f in fields(ScoreRow))


# ---- input checks ---------------------------------------------------------------------------


def check_plan(plan, *, token: str = "?") -> np.ndarray:
    """The planner's plan as float64 [8, 3], else a UserError naming `trajectory`."""
    a = np.asarray(plan, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise UserError(f"scene {token}: plan must have shape [8, 3] (x, y, heading)", key="trajectory",
                        value=tuple(a.shape))
    if a.shape[0] != NUM_POSES:
        raise UserError(f"scene {token}: plan needs {NUM_POSES} poses at 0.5 s, got {a.shape[0]}",
                        key="trajectory", value=tuple(a.shape))
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise UserError(f"scene {token}: plan contains NaN or inf (first at pose {bad[0]}, column {bad[1]})",
                        key="trajectory")
    return a


def human_plan(record: SceneRecord) -> np.ndarray:
    """The logged future at 0.5 s as an 8-pose plan [8, 3] in the current ego frame."""
    idx = CURRENT_INDEX + STEPS_PER_POSE * np.arange(1, NUM_POSES + 1)
    return poses_world_to_ego(record.ego_log[idx, :3], record.ego_pose)


# ---- sub-metrics on simulated rows ----------------------------------------------------------


def _ddc(geo: SceneGeometry, states: np.ndarray, areas, cfg: ScorerConfig, *, boxes=None) -> np.ndarray:
    centre = (collision.ego_boxes(states) if boxes is None else boxes)[..., :2]
    step = np.r_["-1", np.zeros(states.shape[:1] + (1,)), np.linalg.norm(np.diff(centre, axis=1), axis=-1)]
    mask = areas.oncoming & ~areas.in_intersection if cfg.ddc_skip_intersections else areas.oncoming
    c = np.cumsum(step * mask, axis=1)  # against-traffic distance up to each step
    w = min(cfg.ddc_window_steps, c.shape[1] - 1)
    worst = np.max(c[:, w:] - c[:, :-w], axis=1)  # sums of w consecutive displacements (step[0] = 0)
    return np.where(worst < cfg.ddc_full, 1.0, np.where(worst < cfg.ddc_half, 0.5, 0.0))


def _lk(areas, cfg: ScorerConfig) -> np.ndarray:
    """0 where the deviation exceeds the bound for `lk_max_steps` consecutive non-intersection steps.

    Steps inside intersections neither count nor reset the run: the run length at t is the
    number of counted off-centre steps since the last counted on-centre step.
    """
    off = areas.lane_deviation > cfg.lk_max_deviation
    counted = ~areas.in_intersection
    c = np.cumsum(off & counted, axis=1)  # counted off-centre steps so far
    steps = np.arange(off.shape[1])
    reset = np.maximum.accumulate(np.where(counted & ~off, steps, -1), axis=1)  # last on-centre step
    before = np.where(reset >= 0, np.take_along_axis(c, np.maximum(reset, 0), axis=1), 0)
    return np.where((c - before >= cfg.lk_max_steps).any(1), 0.0, 1.0)


def _rows(areas, n: int):
    """The first n rows of an EgoAreas."""
    return type(areas)(**{k: v[:n] for k, v in vars(areas).items()})


def row_metrics(geo: SceneGeometry, states: np.ndarray, cfg: ScorerConfig, *,
                scored: int = FIRST_PROPOSAL) -> dict[str, np.ndarray]:
    """Every per-row sub-metric except EP and EC, for states [N, 41, 9]. Values [N].

    LK and HC enter only the scores of the first `scored` rows (the planner's and the human's; for
    `score_candidates` every candidate's too), so the reference proposal rows carry 1.
    """
    boxes = collision.ego_boxes(states)  # shared by every sub-metric below
    areas = ego_areas(geo, states, cfg, deviation_rows=scored, boxes=boxes)
    lk, hc = np.ones(len(states)), np.ones(len(states))
    lk[:scored] = _lk(_rows(areas, scored), cfg)
    hc[:scored] = comfort.history_comfort(geo.record.ego_log[:CURRENT_INDEX], states[:scored], cfg)
    nc, overlaps, first = collision.no_collision(geo, states, areas, cfg, boxes=boxes)
    centre = boxes[:, [0, -1], :2]
    s = path_progress(geo, centre)
    return {
        "nc": nc,
        "dac": np.where(areas.non_drivable.any(1), 0.0, 1.0),
        "ddc": _ddc(geo, states, areas, cfg, boxes=boxes),
        "tlc": np.where(red_light_violation(geo, states, boxes=boxes), 0.0, 1.0),
        "ttc": collision.time_to_collision(geo, states, areas, first, cfg, boxes=boxes,
                                          overlaps=overlaps),
        "c": comfort.comfort(states, cfg),
        "lk": lk,
        "hc": hc,
        "progress": np.maximum(s[:, 1] - s[:, 0], 0.0),
    }


# ---- scores ---------------------------------------------------------------------------------


def pdms_formula(m: dict, cfg: ScorerConfig):
    """PDMS v1.1 = NC DAC (5 TTC + 5 EP + 2 C) / 12 (EP under the key 'ep_pdms')."""
    w = cfg.pdms_weights
    weighted = (w["ttc"] * m["ttc"] + w["ep"] * m["ep_pdms"] + w["c"] * m["c"]) / sum(w.values())
    return m["nc"] * m["dac"] * weighted


def epdms_formula(m: dict, cfg: ScorerConfig):
    """EPDMS v2 = NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16."""
    w = cfg.epdms_weights
    weighted = sum(w[k] * m[k] for k in w) / sum(w.values())
    return np.prod([m[k] for k in EPDMS_MULTIPLIERS], axis=0) * weighted


def ep_v11(raw: np.ndarray, mult: np.ndarray, ref_raw: float, ref_mult: float, cfg: ScorerConfig):
    """v1.1 EP: masked progress over the better masked progress; 1 (0 if masked out) below 5 m."""
    norm = np.maximum(raw * mult, ref_raw * ref_mult)
    ratio = raw * mult / np.maximum(norm, 1e-9)
    return np.where(norm > cfg.ep_min_progress, ratio, np.where(mult > 0, 1.0, 0.0))


def ep_v2(raw: np.ndarray, mult: np.ndarray, ref_raw: float, ref_mult: float, cfg: ScorerConfig):
    """v2 EP: own (unmasked) progress over the best masked progress, clipped; 1 below 5 m."""
    norm = np.maximum(raw * mult, ref_raw * ref_mult)
    return np.where(norm > cfg.ep_min_progress, np.clip(raw / np.maximum(norm, 1e-9), 0, 1), 1.0)


def _with_ep(m: dict, cfg: ScorerConfig, first: int = FIRST_PROPOSAL) -> tuple[dict, int]:
    """Add EP to every row: pick the reference among the proposals (rows `first`..), then normalise
    by it. Each row's EP depends only on its own progress and the reference's, so any number of
    planner rows can share one call."""
    raw = m["progress"]
    m11, m2 = m["nc"] * m["dac"], np.prod([m[k] for k in EPDMS_MULTIPLIERS], axis=0)
    props = slice(first, None)
    best = np.max(raw[props] * m11[props])
    own = dict(m, ep_pdms=ep_v11(raw, m11, best, 1.0, cfg), ec=np.ones_like(raw))
    ref = first + int(np.argmax(pdms_formula({k: v[props] for k, v in own.items()}, cfg)))
    m = dict(m, ep_pdms=ep_v11(raw, m11, raw[ref], m11[ref], cfg), ep=ep_v2(raw, m2, raw[ref], m2[ref], cfg))
    return m, ref


def _reach(record: SceneRecord, plan: np.ndarray) -> float:
    """Metres from the ego that the planner, the human or a proposal can reach in the horizon."""
    v0 = float(np.hypot(*record.ego_log[CURRENT_INDEX, 3:5]))
    extent = max(np.abs(plan[:, :2]).max(), np.abs(human_plan(record)[:, :2]).max(), v0 * 4.0 + 12.0)
    return float(extent) + 10.0  # box size and tracker overshoot


@dataclass
class SceneSim:
    """One scene's simulated rows [2 + Q, 41, 9] and their metrics (EC not yet set)."""

    record: SceneRecord
    states: np.ndarray
    metrics: dict
    reference: int
    plans: np.ndarray | None = None  # [2 + Q, 8, 3] the simulated plans (planner, human, proposals)


def simulate_scenes(records: Sequence[SceneRecord], plans: np.ndarray, cfg: ScorerConfig,
                    ref_cfg: ReferenceConfig) -> list[SceneSim]:
    """Simulate the planner, the human and the proposals of many scenes in one tracker call."""
    geos = [build_geometry(r, cfg, reach=_reach(r, p)) for r, p in zip(records, plans)]
    proposals = reference_proposals(geos, ref_cfg, dt=cfg.dt, horizon_steps=cfg.horizon_steps)
    batch = [np.concatenate([p[None], human_plan(r)[None], q]) for r, p, q in zip(records, plans, proposals)]
    sizes = [len(b) for b in batch]
    initial = np.concatenate([np.repeat(r.ego_log[CURRENT_INDEX][None], n, 0) for r, n in zip(records, sizes)])
    states = control.simulate_plan(initial, np.concatenate(batch))
    out, start = [], 0
    for rec, geo, n in zip(records, geos, sizes):
        st = states[start:start + n]
        start += n
        m, ref = _with_ep(row_metrics(geo, st, cfg), cfg)
        out.append(SceneSim(rec, st, m, ref, batch[len(out)]))
    return out


# Per-candidate targets of the `scorer` planning head (gfexp.models.heads.scorer): the sub-metrics a
# single frame defines (EC needs the plan of 0.5 s earlier), then the unfiltered EPDMS (EC = 1) and PDMS.
CANDIDATE_METRICS = ("nc", "dac", "ddc", "tlc", "ttc", "ep", "c", "lk", "hc")
CANDIDATE_COLUMNS = CANDIDATE_METRICS + ("epdms", "pdms")


def score_candidates(records: Sequence[SceneRecord], candidates: np.ndarray, cfg: ScorerConfig,
                     ref_cfg: ReferenceConfig) -> np.ndarray:
    """Score K candidate plans per scene as if each were the planner's, in one tracker call.

    Args:
        candidates: [S, K, 8, 3] plans in each scene's current ego frame.
    Returns:
        [S, K, len(CANDIDATE_COLUMNS)] float32: each candidate's sub-metrics (unfiltered: a target of
        what the plan does, not of what the human filter forgives), its EPDMS with EC = 1 and PDMS.
        Row for row equal to `score_scene` on that candidate alone (tests/eval/test_candidates.py).
    """
    candidates = np.asarray(candidates, dtype=np.float64)
    k = candidates.shape[1]
    geos = [build_geometry(r, cfg, reach=_reach(r, c.reshape(-1, 3))) for r, c in zip(records, candidates)]
    proposals = reference_proposals(geos, ref_cfg, dt=cfg.dt, horizon_steps=cfg.horizon_steps)
    # rows per scene: the K candidates, the human (its rows keep LK/HC as score_scene computes them),
    # then the reference proposals
    batch = [np.concatenate([c, human_plan(r)[None], q]) for r, c, q in zip(records, candidates, proposals)]
    initial = np.concatenate([np.repeat(r.ego_log[CURRENT_INDEX][None], len(b), 0) for r, b in zip(records, batch)])
    states = control.simulate_plan(initial, np.concatenate(batch))
    out, start = [], 0
    for geo, b in zip(geos, batch):
        st = states[start:start + len(b)]
        start += len(b)
        m, _ = _with_ep(row_metrics(geo, st, cfg, scored=k + 1), cfg, first=k + 1)
        m = {key: v[:k].astype(float) for key, v in m.items()}
        m["ec"] = np.ones(k)
        cols = [m[c] for c in CANDIDATE_METRICS] + [epdms_formula(m, cfg), pdms_formula(m, cfg)]
        out.append(np.stack(cols, -1))
    return np.stack(out).astype(np.float32) if out else np.zeros((0, k, len(CANDIDATE_COLUMNS)), np.float32)


def reference_plans(records: Sequence[SceneRecord], *, config: ScorerConfig | None = None,
                    reference: ReferenceConfig | None = None, chunk: int = 16) -> np.ndarray:
    """The scorer's own EP reference of each scene as a plan [S, 8, 3] (current ego frame).

    This is the PDM-Closed style planner: the proposals of `reference.py`, simulated and scored
    with the true (logged) agents exactly as `score_split` does, the best by PDMS picked. Which
    proposal wins does not depend on the planner's row, so a standstill plan fills that slot.
    """
    cfg, ref_cfg = config or ScorerConfig(), reference or ReferenceConfig()
    out = []
    for i in range(0, len(records), chunk):
        part = records[i:i + chunk]
        for sim in simulate_scenes(part, np.zeros((len(part), NUM_POSES, 3)), cfg, ref_cfg):
            out.append(sim.plans[sim.reference])
    return np.stack(out) if out else np.zeros((0, NUM_POSES, 3))


def finish_row(sim: SceneSim, prev: SceneSim | None, cfg: ScorerConfig) -> ScoreRow:
    """EC from the previous frame, the human filter, PDMS and EPDMS of the planner's row."""
    m = {k: v[[AGENT, HUMAN]].astype(float) for k, v in sim.metrics.items()}
    m["ec"] = np.ones(2)
    if prev is not None:
        m["ec"] = comfort.two_frame_comfort(sim.states[[AGENT, HUMAN]], prev.states[[AGENT, HUMAN]], cfg)
    agent = {k: float(v[0]) for k, v in m.items()}
    human = {k: float(v[1]) for k, v in m.items()}
    filtered = [k for k in FILTERED if cfg.human_filter and human[k] == 0.0]
    scored = dict(agent, **{k: 1.0 for k in filtered})
    return ScoreRow(
        token=sim.record.token, scenario=sim.record.scenario,
        **{k: agent[k] for k in SUBMETRICS}, progress=agent["progress"],
        pdms=float(pdms_formula(agent, cfg)), epdms=float(epdms_formula(scored, cfg)),
        human_epdms=float(epdms_formula(human, cfg)), has_prev=prev is not None,
        filtered=";".join(filtered),
    )


def score_scene(record: SceneRecord, plan_ego, *, prev: tuple[SceneRecord, np.ndarray] | None = None,
                config: ScorerConfig | None = None, reference: ReferenceConfig | None = None) -> ScoreRow:
    """Score one plan [8, 3] (current ego frame) on its scene.

    Args:
        prev: the scene and plan of the token 0.5 s earlier (for EC); None scores EC = 1.
    """
    cfg, ref_cfg = config or ScorerConfig(), reference or ReferenceConfig()
    records = [record] + ([prev[0]] if prev is not None else [])
    plans = [check_plan(plan_ego, token=record.token)]
    if prev is not None:
        plans.append(check_plan(prev[1], token=prev[0].token))
    sims = simulate_scenes(records, np.stack(plans), cfg, ref_cfg)
    return finish_row(sims[0], sims[1] if prev is not None else None, cfg)


def score_split(records: Sequence[SceneRecord], plans, *, config: ScorerConfig | None = None,
                reference: ReferenceConfig | None = None, chunk: int = 16) -> list[ScoreRow]:
    """Score plans [S, 8, 3] on their records; EC pairs tokens with their `prev_token`.

    `chunk` scenes share one tracker call and one IDM rollout (results agree to ~1e-14 across chunk sizes;
    8-16 is fastest on a 2-core CPU: larger batches fall out of cache).
    """
    cfg, ref_cfg = config or ScorerConfig(), reference or ReferenceConfig()
    if len(plans) != len(records):
        raise UserError(f"{len(plans)} plans for {len(records)} scenes", key="trajectory")
    plans = np.stack([check_plan(p, token=r.token) for r, p in zip(records, plans)]) if len(records) else []
    sims: dict[str, SceneSim] = {}
    bar = progress(total=len(records), desc="scoring")
    for i in range(0, len(records), chunk):
        for sim in simulate_scenes(records[i:i + chunk], plans[i:i + chunk], cfg, ref_cfg):
            sims[sim.record.token] = sim
        bar.update(len(records[i:i + chunk]))
    bar.close()
    return [finish_row(sims[r.token], sims.get(r.prev_token) if r.prev_token else None, cfg) for r in records]


def aggregate(rows: Sequence[ScoreRow]) -> dict:
    """Means over scenes of every sub-metric, PDMS and EPDMS, plus counts (NAVSIM: mean of rows)."""
    if not rows:
        return {"scenes": 0}
    out = {k: float(np.mean([getattr(r, k) for r in rows])) for k in SUBMETRICS + ("pdms", "epdms")}
    out["human_epdms"] = float(np.mean([r.human_epdms for r in rows]))
    out["scenes"] = len(rows)
    out["scenes_with_prev"] = int(sum(r.has_prev for r in rows))
    out["filtered_scenes"] = int(sum(bool(r.filtered) for r in rows))
    return out

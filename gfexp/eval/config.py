"""The `eval:` block of an experiment config, and the scorer's thresholds.

Every threshold of the PDM score is a named field with NAVSIM's default (docs/reference.md §3); fields
that are gfexp's own choice where NAVSIM's map model differs from ours say so with "gfexp choice".
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, ValidationInfo, field_validator

from gfexp.configbase import MAX_BATCH, Component, Strict, cite

Weight = Annotated[float, Field(ge=0)]
# The sub-scores each weighted average may weigh (gfexp.eval.pdm pdms_formula / epdms_formula).
# The scorer's own version, part of every evaluation's definition (gfexp.eval.records): bump it when
# an unchanged ScorerConfig gives other numbers. 2: EC is no longer filtered by the human (NAVSIM).
SCORER_VERSION = "gfexp-pdm-2"
WEIGHTED_TERMS = {"pdms_weights": ("ttc", "ep", "c"), "epdms_weights": ("ep", "ttc", "lk", "hc", "ec")}


class ScorerConfig(Strict):
    """Thresholds and weights of PDMS (NAVSIM v1.1) and EPDMS (NAVSIM v2).

    Every float is finite (the `Strict` base); weights are >= 0 with a positive sum, over the
    terms their formula has (PDMS needs all three).
    """

    # ---- simulation ------------------------------------------------------------------------
    horizon_steps: int = Field(40, ge=1)  # 10 Hz over 4 s -> 41 states (NAVSIM proposal_sampling)
    dt: float = Field(0.1, gt=0)  # s between simulated states

    # ---- NC: no at-fault collision ---------------------------------------------------------
    stopped_speed: float = 0.05  # m/s: ego or track below this counts as stopped (get_collision_type)
    behind_angle_deg: float = 150.0  # agent behind the ego when |bearing| > this (nuPlan is_agent_behind)
    ahead_angle_deg: float = 30.0  # agent ahead of the ego when |bearing| < this (nuPlan is_agent_ahead)
    nc_static_score: float = 0.5  # at-fault collision with a static object
    # ---- TTC -------------------------------------------------------------------------------
    ttc_offsets: tuple[int, ...] = (0, 3, 6, 9)  # steps of forward projection (0..0.9 s)
    ttc_min_speed: float = 5e-3  # m/s: no TTC check below this ego speed
    # ---- DDC -------------------------------------------------------------------------------
    ddc_window_steps: int = 10  # 1 s sliding window
    ddc_full: float = 2.0  # m of against-traffic progress: below -> 1
    ddc_half: float = 6.0  # m: below -> 0.5, else 0
    ddc_skip_intersections: bool = True  # v2 ignores steps inside intersections
    # ---- TLC -------------------------------------------------------------------------------
    # gfexp choice: NAVSIM's red-light object is the whole lane-connector polygon; our connectors
    # cross each other inside intersections, so the object is the connector's first metres only.
    red_light_zone_m: float = 2.0
    # ---- LK --------------------------------------------------------------------------------
    lk_max_deviation: float = 0.5  # m from the centreline
    lk_max_steps: int = 20  # ceil(2.0 s / 0.1 s) consecutive steps
    # ---- EP --------------------------------------------------------------------------------
    ep_min_progress: float = 5.0  # m: below this normaliser, EP = 1 (v1.1 and v2)
    # ---- comfort (C, HC): bounds must hold at every step -----------------------------------
    max_lon_accel: float = 2.40  # m/s^2
    min_lon_accel: float = -4.05  # m/s^2
    max_abs_lat_accel: float = 4.89  # m/s^2
    max_abs_jerk: float = 8.37  # m/s^3
    max_abs_lon_jerk: float = 4.13  # m/s^3
    max_abs_yaw_accel: float = 1.93  # rad/s^2
    max_abs_yaw_rate: float = 0.95  # rad/s
    accel_window: int = 8  # Savitzky-Golay window / order for accelerations
    accel_poly: int = 2
    jerk_window: int = 15
    jerk_poly: int = 2
    yaw_window: int = 5  # yaw rate (poly 2) and yaw acceleration (poly 3)
    # ---- EC: two-frame extended comfort ----------------------------------------------------
    ec_shift_steps: int = 5  # round(0.5 s / 0.1 s)
    ec_max_accel_rms: float = 0.7  # m/s^2
    ec_max_jerk_rms: float = 0.5  # m/s^3
    ec_max_yaw_rate_rms: float = 0.1  # rad/s
    ec_max_yaw_accel_rms: float = 0.1  # rad/s^2
    # ---- aggregation -----------------------------------------------------------------------
    pdms_weights: dict[str, Weight] = {"ttc": 5.0, "ep": 5.0, "c": 2.0}  # v1.1 (DDC weight 0)
    epdms_weights: dict[str, Weight] = {"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0, "ec": 2.0}  # v2
    human_filter: bool = True  # v2 false-positive filter: m(agent) := 1 where m(human) = 0

    @field_validator("pdms_weights", "epdms_weights")
    @classmethod
    def _weights_fit_the_formula(cls, weights: dict[str, float], info: ValidationInfo):
        terms = WEIGHTED_TERMS[info.field_name]
        unknown = sorted(set(weights) - set(terms))
        if unknown:
            raise ValueError(f"{unknown[0]!r} is not a weighted term; allowed: {', '.join(terms)}")
        if info.field_name == "pdms_weights" and set(weights) != set(terms):
            raise ValueError(f"needs a weight for each of {', '.join(terms)}")
        if sum(weights.values()) <= 0:
            raise ValueError("the weights must not all be 0 (their sum divides the score)")
        return weights


class ReferenceConfig(Strict):
    """The PDM-Closed style reference planner that normalises EP (docs/reference.md §3.1)."""

    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)  # x the lane speed limit
    lateral_offsets: tuple[float, ...] = (-1.0, 0.0, 1.0)  # m from the route centreline
    fallback_speed: float = 15.0  # m/s when a lane has no speed limit
    idm_min_gap: float = 1.0  # m
    idm_headway: float = 1.5  # s
    idm_accel_max: float = 1.5  # m/s^2
    idm_decel_max: float = 3.0  # m/s^2
    idm_exponent: float = 4.0
    map_radius: float = 100.0  # m: agents farther than this from the ego at every step are ignored
    # gfexp choice: our maps give turns the road's speed limit, so without a curvature cap the
    # reference takes every turn at full speed; PDM-Closed relies on the map's lower limits there.
    curve_lat_accel: float | None = 3.0  # m/s^2; None disables the cap
    curve_lookahead_m: float = 30.0
    curve_smoothing_m: float = 5.0
    # gfexp choice: an agent blocks the reference when its box reaches this close to the
    # (offset) centreline, measured laterally beyond the ego's half width.
    corridor_margin: float = 0.3  # m


LEADERBOARD = "CARLA: leaderboard infraction coefficient"
Coefficient = Annotated[float, Field(ge=0, le=1)]


class Penalties(Strict):
    """Multiplicative infraction coefficients of the driving score, one factor per infraction."""

    pedestrian: Coefficient = Field(0.50, json_schema_extra=cite(f"{LEADERBOARD}, collision with a pedestrian"))
    vehicle: Coefficient = Field(0.60, json_schema_extra=cite(f"{LEADERBOARD}, collision with a vehicle"))
    static: Coefficient = Field(0.65, json_schema_extra=cite(f"{LEADERBOARD}, collision with a static object"))
    red_light: Coefficient = Field(0.70, json_schema_extra=cite(f"{LEADERBOARD}, running a red light"))
    stop_sign: Coefficient = Field(0.80, json_schema_extra=cite(
        f"{LEADERBOARD}, running a stop sign (the world has no stop signs yet: never applied)"))
    off_road: Coefficient = Field(0.70, json_schema_extra=cite(
        "gfexp: CARLA drops the off-road share from route completion instead; a factor per "
        "excursion (as heavy as a red light) keeps route completion a distance"))
    route_deviation: Coefficient = Field(0.70, json_schema_extra=cite(
        "gfexp: CARLA ends the route without a factor; gfexp ends it and also multiplies, so "
        "leaving the route scores below stopping where it happened"))


class ClosedLoopConfig(Strict):
    """`eval.closed_loop`: drive routes closed loop (gfexp.eval.closed_loop) instead of scoring
    open-loop plans. Absent (null) in every open-loop config, so their run ids and record keys
    are as before."""

    routes: str = Field("ci", json_schema_extra=cite(
        "gfexp: the 9-route set (one per scenario kind), seconds per planner; `default` 45, `full` 220"))
    replan_steps: int = Field(5, ge=1, le=40, json_schema_extra=cite(
        "Bench2Drive: agents replan at 2 Hz (5 steps of the 10 Hz tracker)"))
    timeout_s: float = Field(10.0, gt=0, json_schema_extra=cite(
        "gfexp: time budget = this + route length / timeout_speed"))
    timeout_speed: float = Field(4.0, gt=0, json_schema_extra=cite(
        "gfexp: m/s; a 190 m route gets 57 s, room for a red light and a give-way wait"))
    blocked_s: float = Field(30.0, gt=0, json_schema_extra=cite(
        "gfexp: CARLA's 180 s scaled to routes of ~200 m; longer than any red phase (22 s)"))
    blocked_m: float = Field(0.5, gt=0, json_schema_extra=cite(
        "gfexp: metres of route progress within blocked_s below which the ego is blocked"))
    route_deviation_m: float = Field(7.0, gt=0, json_schema_extra=cite(
        "gfexp: CARLA's 30 m at Town scale; here two lanes (2 x 3.5 m) from the route"))
    penalties: Penalties = Field(Penalties(), json_schema_extra=cite(
        "CARLA: the leaderboard's coefficients; off_road and route_deviation are gfexp's (see each)"))


class EvalConfig(Strict):
    split: str = "test"
    human_filter: bool = True  # NAVSIM v2 false-positive penalty filter
    # POSTPROC entry applied to trajectories before scoring: a name, or {name, params} for its
    # parameters (a plain name keeps the resolved config, and so every run id, as it was)
    postproc: str | Component | None = None
    miou: bool = True
    batch_size: int = Field(8, ge=1, le=MAX_BATCH)  # planner batch during evaluation (does not change results)
    metrics: list[str] = ["per_scenario", "failures"]  # METRIC registry entries computed after scoring
    scorer: ScorerConfig = ScorerConfig()
    reference: ReferenceConfig = ReferenceConfig()
    closed_loop: ClosedLoopConfig | None = None  # set: drive routes closed loop (`--closed-loop`)


def eval_dump(ev: EvalConfig) -> dict:
    """The plain form of an eval block as configs resolve it: an absent `closed_loop` is left out,
    so open-loop blocks (and the keys and run ids hashed from them) are as before it existed."""
    out = ev.model_dump(mode="json")
    if out.get("closed_loop") is None:
        out.pop("closed_loop", None)
    return out


def postproc_spec(spec) -> tuple[str | None, dict]:
    """(name, params) of an `eval.postproc` value: None, a name, or a {name, params} block (torch-free,
    so config checks and eval records read it without importing the post-processors)."""
    if spec is None or isinstance(spec, str):
        return spec, {}
    if isinstance(spec, dict):
        return spec.get("name"), dict(spec.get("params") or {})
    return spec.name, dict(spec.params)

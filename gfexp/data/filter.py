"""The scene filter: drop generated scenes that a trivial planner already solves.

NAVSIM curated `navtrain` / `navtest` so that a planner has to perceive: its splits are "filtered
for challenging scenarios" and hold "non-trivial driving scenes" (navsim `docs/splits.md`, every
version v1.0 .. 0a380a9); its first README (devkit v0.1, commit 51cecd5, `README.md` line 20) names
the rule: "Critical scenario sampling, focusing on situations with intention changes where the ego
history cannot be extrapolated into a plan". The extrapolation is NAVSIM's `ConstantVelocityAgent`
(navsim `navsim/agents/constant_velocity_agent.py`: speed = |v| of the last ego status, 8 poses at
0.5 s straight along the current heading, heading 0), scored with the PDM score (v1, the metric of
the time). The cut-off itself is in the NAVSIM paper (Dauner et al., NeurIPS 2024, arXiv
2406.15349), not in the devkit: a scene is dropped when the constant-velocity agent's PDMS exceeds
0.8. **Unverified**: that number is recalled from the paper, which could not be read from here;
it is a labelled config value (`max_score`), not a hidden constant.

gfexp applies the rule at generation time, per scene: after a scene's episode is simulated, the
trivial planner's plan is scored on the scene's tokens with gfexp's own scorer (`gfexp.eval.pdm`,
default `ScorerConfig`), and the whole scene (all its tokens, so two-frame EC pairs stay intact) is
dropped when the scores say the planner solves it. Generation then tries further scene seeds until
the split has the requested number of kept scenes (`gfexp.data.sources.synthetic`).

    data:
      filter: none                       # keep every scene
      filter: navsim                     # NAVSIM's rule with its defaults (below)
      filter: {name: navsim, planner: constant_velocity, metric: pdms, max_score: 0.8, reduce: any}

Left unset (null), the filter is the preset's default, `default_filter(preset)`: none for `tiny`
(CPU tests and smoke runs), NAVSIM's rule for `small` and `paper`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
from pydantic import Field, model_validator

from gfexp.configbase import Strict, cite
from gfexp.errors import UserError

NUM_POSES = 8  # NAVSIM TrajectorySampling(time_horizon=4, interval_length=0.5)
POSE_INTERVAL_S = 0.5
PLANNERS = ("constant_velocity", "standstill")
Planner = Literal["constant_velocity", "standstill"]


class SceneFilter(Strict):
    """`data.filter`: which trivial planner, scored how, drops a scene above which score."""

    name: Literal["none", "navsim"] = Field("navsim", json_schema_extra=cite(
        "NAVSIM: navtrain / navtest are filtered for non-trivial scenes (docs/splits.md)"))
    # The trivial planner(s); with several, a scene is dropped when any of them solves it.
    # NAVSIM: constant velocity only (`standstill` is a gfexp option, see docs/data.md).
    planner: tuple[Planner, ...] = Field(("constant_velocity",), min_length=1, json_schema_extra=cite(
        "NAVSIM: the ConstantVelocityAgent (navsim/agents/constant_velocity_agent.py); standstill is gfexp's"))
    metric: Literal["pdms", "epdms"] = Field("pdms", json_schema_extra=cite(
        "NAVSIM: the PDM score v1, the metric of the time (2024)"))
    # drop when the planner scores above this
    max_score: float = Field(0.8, ge=0.0, le=1.0, json_schema_extra=cite(
        "NAVSIM: 0.8, recalled from the NAVSIM paper (Dauner et al. 2024), which could not be read from here: "
        "unverified"))
    # How a scene's token scores decide (a scene is kept or dropped whole): `any` drops the scene
    # when any token scores above max_score, so every kept token passes NAVSIM's per-token test;
    # `all` drops it only when every token does; `mean` compares the tokens' mean.
    reduce: Literal["any", "all", "mean"] = Field("any", json_schema_extra=cite(
        "NAVSIM: a per-token rule; 'any' keeps only scenes whose every token passes it (gfexp keeps scenes whole)"))
    # Cap on generated scene seeds per requested scene; past it, generation stops with an error.
    max_attempts_per_scene: int = Field(10, ge=1, le=1000, json_schema_extra=cite(
        "gfexp: a cap on generation time; changes no kept scene"))

    @model_validator(mode="before")
    @classmethod
    def _from_name(cls, data):
        """`filter: none` / `filter: navsim` are short for `{name: ...}` with the defaults;
        `planner: constant_velocity` for a one-element list."""
        if isinstance(data, str):
            return {"name": data}
        if not isinstance(data, (dict, SceneFilter)):
            raise ValueError("the scene filter is 'none', 'navsim' or a mapping {name: navsim, max_score: ...}")
        if isinstance(data, dict) and isinstance(data.get("planner"), str):
            return {**data, "planner": (data["planner"],)}
        return data

    @property
    def active(self) -> bool:
        return self.name != "none"


NAVSIM_RULE = SceneFilter()
# The default filter of each preset, applied when `data.filter` is left unset. `small` is named
# here ahead of its preset: adding it to `contract.PRESETS` and to the `preset` Literals of
# DataConfig and GeneratorConfig turns the filter on with it.
DEFAULT_FILTER_BY_PRESET: dict[str, SceneFilter | None] = {
    "tiny": None,
    "small": NAVSIM_RULE,
    "paper": NAVSIM_RULE,
}


def default_filter(preset: str) -> SceneFilter | None:
    """The filter a preset uses when `data.filter` is unset; None keeps every scene."""
    if preset not in DEFAULT_FILTER_BY_PRESET:
        raise UserError("no default scene filter for this preset; set data.filter", key="data.filter",
                        value=preset, allowed=sorted(DEFAULT_FILTER_BY_PRESET))
    return DEFAULT_FILTER_BY_PRESET[preset]


def resolve_filter(value: SceneFilter | None, preset: str) -> SceneFilter | None:
    """The filter in effect: unset -> the preset's default; `none` -> None (keep every scene)."""
    if value is None:
        return default_filter(preset)
    return value if value.active else None


# ---- trivial planners (pure functions; gfexp_baselines has the full planners) ------------------


def constant_velocity_plan(velocity_xy, num_poses: int = NUM_POSES, interval_s: float = POSE_INTERVAL_S
                           ) -> np.ndarray:
    """NAVSIM's constant-velocity plan [num_poses, 3] in the current ego frame.

    The current speed |v| (ego-frame velocity, as in the status feature) held along the current
    heading: poses ((k + 1) dt |v|, 0, 0), as `ConstantVelocityAgent.compute_trajectory`.
    """
    speed = float(np.hypot(*np.asarray(velocity_xy, dtype=np.float64)[:2]))
    t = (np.arange(num_poses) + 1) * interval_s
    return np.stack([t * speed, np.zeros(num_poses), np.zeros(num_poses)], -1)


def standstill_plan(num_poses: int = NUM_POSES) -> np.ndarray:
    """Stay where the ego is: [num_poses, 3] zeros."""
    return np.zeros((num_poses, 3))


def trivial_plan(record, planner: str) -> np.ndarray:
    """The trivial planner's plan for a scene record (velocity from the current ego state)."""
    from gfexp.data.records import CURRENT_INDEX, Ego

    if planner == "constant_velocity":
        return constant_velocity_plan(record.ego_log[CURRENT_INDEX, [Ego.VX, Ego.VY]])
    if planner == "standstill":
        return standstill_plan()
    raise UserError("unknown trivial planner", key="data.filter.planner", value=planner, allowed=PLANNERS)


# ---- the verdict on one scene ----------------------------------------------------------------


@dataclass
class Verdict:
    """Whether a scene is kept, and each trivial planner's score on each of its tokens."""

    kept: bool
    score: float  # the reduced score compared with max_score (the highest over the planners)
    scores: dict[str, list[float]] = field(default_factory=dict)  # planner -> per token, records' order

    def as_dict(self) -> dict:
        return {"kept": self.kept, "score": self.score, "scores": self.scores}


def judge_scene(records: Sequence, rule: SceneFilter, *, scorer=None, reference=None) -> Verdict:
    """Score the trivial planner(s) on a scene's tokens and decide whether the scene stays.

    Tokens of one scene are scored in one call, so a token's two-frame EC uses its `prev_token`
    (as `score_split` pairs them). The scene is dropped when, for any planner, the token scores
    reduced by `rule.reduce` exceed `rule.max_score`.
    """
    from gfexp.eval.config import ReferenceConfig, ScorerConfig
    from gfexp.eval.pdm import finish_row, simulate_scenes

    cfg, ref_cfg = scorer or ScorerConfig(), reference or ReferenceConfig()
    reduce = {"any": max, "all": min, "mean": lambda s: float(np.mean(s))}[rule.reduce]
    scores, reduced = {}, []
    for planner in rule.planner:
        plans = np.stack([trivial_plan(r, planner) for r in records])
        sims = {s.record.token: s for s in simulate_scenes(list(records), plans, cfg, ref_cfg)}
        rows = [finish_row(sims[r.token], sims.get(r.prev_token) if r.prev_token else None, cfg)
                for r in records]
        scores[planner] = [float(getattr(row, rule.metric)) for row in rows]
        reduced.append(float(reduce(scores[planner])))
    return Verdict(kept=not max(reduced) > rule.max_score, score=max(reduced), scores=scores)

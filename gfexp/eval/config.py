"""The `eval:` block of an experiment config."""

from __future__ import annotations

from gfexp.configbase import Strict


class EvalConfig(Strict):
    split: str = "test"
    human_filter: bool = True  # NAVSIM v2 false-positive penalty filter
    postproc: str | None = None  # POSTPROC registry name applied to trajectories before scoring
    miou: bool = True

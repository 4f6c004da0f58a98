"""The `data:` block of an experiment config."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from gfexp.configbase import MAX_SCENES, MAX_WORKERS, Seed, Strict
from gfexp.data.filter import SceneFilter


class DataConfig(Strict):
    """Which data, and how much. `source` picks the DATASET entry; the keys from `preset` to
    `filter` are the synthetic world's, and a source with keys of its own reads them from its own
    block (`navsim:`), which that source's `check` validates: `data.source: navsim` plus
    `data.navsim: {...}` is how a sweep switches source."""

    source: str = "synthetic"  # DATASET registry name
    preset: Literal["tiny", "small", "paper"] = "tiny"
    root: str = "results/data"  # generated datasets live here, one content-addressed folder each
    seed: Seed = 0  # world seed (independent of the training seed)
    train_scenes: int = Field(64, ge=1, le=MAX_SCENES)
    val_scenes: int = Field(16, ge=1, le=MAX_SCENES)
    test_scenes: int = Field(32, ge=1, le=MAX_SCENES)
    scenario_mix: dict[str, float] = {}  # scenario kind -> weight; empty = every kind equally
    world: dict = {}  # gfexp.world.scenarios.WorldConfig fields (lanes, densities, ...)
    sensors: dict = {}  # gfexp.world.sample.SensorConfig fields (LiDAR beams, noise, camera rig)
    # Scenes a trivial planner already solves are dropped at generation time (gfexp.data.filter):
    # `none`, `navsim` or {name: navsim, max_score: ...}; unset = the preset's default_filter.
    filter: SceneFilter | None = None
    navsim: dict = {}  # the navsim source's block (gfexp.data.sources.navsim.source.NavsimConfig)
    num_workers: int = Field(0, ge=0, le=MAX_WORKERS)  # loader processes; does not change results
    # The navsim source's own block (gfexp.data.sources.navsim: its `check` validates the keys).
    # Empty is left out of the resolved config, so synthetic runs keep their ids.
    navsim: dict = {}

"""Sanity on the world's own scenes: the expert's log must score (nearly) full marks.

This is the check docs/reference.md §5 asks for before trusting any number: a scorer that fails the
human log is broken (NAVSIM #141: DAC = 0 on new hardware).
"""

import numpy as np
import pytest

from gfexp.eval.config import ScorerConfig
from gfexp.eval.pdm import aggregate, human_plan, score_split
from gfexp.registry import SCENARIO

scenarios = pytest.importorskip("gfexp.world.scenarios")


@pytest.fixture(scope="module")
def expert_rows():
    records = [r for kind in SCENARIO.names() for seed in (0, 1)
               for r in scenarios.generate_episode(kind, seed, samples=2)]
    plans = np.stack([human_plan(r) for r in records])
    return {hf: score_split(records, plans, config=ScorerConfig(human_filter=hf)) for hf in (True, False)}


def test_expert_breaks_no_rule(expert_rows):
    agg = aggregate(expert_rows[False])
    assert agg["scenes"] >= 30 and agg["scenes_with_prev"] == agg["scenes"] // 2
    for name in ("nc", "dac", "ddc", "tlc", "lk"):
        assert agg[name] >= 0.98, (name, agg[name])
    assert agg["ttc"] >= 0.9


def test_human_filter_only_ever_raises_the_score(expert_rows):
    on, off = expert_rows[True], expert_rows[False]
    assert all(a.epdms >= b.epdms - 1e-12 for a, b in zip(on, off))
    # the expert is the human: the filter forgives every zero, so only EP and partial credit remain
    assert all(r.epdms >= 11 / 16 * r.nc * r.ddc - 1e-9 for r in on)


def test_expert_epdms_reaches_the_targets(expert_rows):
    """Measured: 0.949 filtered / 0.908 unfiltered on these 36 scenes (0.955 filtered while the
    filter still forgave EC; NAVSIM never filters EC). What is left is EP in give_way,
    turn_unprotected and the emergency kinds (the expert yields or brakes where the non-reactive
    reference passes safely) and C / HC / EC in the emergency stops."""
    assert aggregate(expert_rows[True])["epdms"] >= 0.94
    assert aggregate(expert_rows[False])["epdms"] >= 0.90

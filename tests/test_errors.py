"""How a UserError lists what is allowed: every value once, a range written as a string intact."""

from __future__ import annotations

import numpy as np
import pytest

from gfexp.data.anchors import kmeans_anchors
from gfexp.errors import UserError, check_choice


def test_an_allowed_range_given_as_a_string_is_one_value_not_its_characters():
    err = UserError("too few", key="anchors.k", value=20, allowed="1..8")
    assert err.allowed == ["1..8"]
    assert str(err) == "key 'anchors.k': too few (got 20); allowed: 1..8"


def test_allowed_values_from_any_iterable_are_listed_in_order():
    assert str(UserError("bad", key="k", value=9, allowed=range(3))).endswith("allowed: 0, 1, 2")
    assert str(UserError("bad", key="k", value="bevv", allowed=("flatten", "bev"))).endswith(
        "allowed: flatten, bev; did you mean 'bev'?")


def test_too_few_trajectories_for_the_anchors_states_the_range_that_works():
    with pytest.raises(UserError) as info:
        kmeans_anchors(np.zeros((8, 8, 2)), 20)
    assert str(info.value).endswith("(got 20); allowed: 1..8")


def test_check_choice_accepts_a_listed_value_and_names_the_others():
    assert check_choice("a", ["a", "b"], key="k") == "a"
    with pytest.raises(UserError, match="allowed: a, b"):
        check_choice("c", ["a", "b"], key="k")


def test_every_block_names_a_bad_key_through_the_one_converter():
    """configbase.parse_block replaced six hand-written converters: each site now names an unknown
    key, its value and the allowed fields the same way (with did-you-mean), and a bad value with
    the field's rule."""
    from gfexp.configbase import parse_block
    from gfexp.data.sources.synthetic import GeneratorConfig
    from gfexp.eval.planners import BasePlanner
    from gfexp.models.backbones import validate_params
    from gfexp.models.heads.base import parse_params
    from gfexp.models.heads.cascade import CascadeHeadParams
    from gfexp.world.scenarios import WorldConfig

    class Planner(BasePlanner):
        Params = CascadeHeadParams  # any Strict model: the conversion is what is tested

    sites = {
        "world.lanez": lambda: WorldConfig.parse({"lanez": 2}, file="exp.yaml"),
        "model.head.params.lanez": lambda: parse_params(CascadeHeadParams, {"lanez": 2}, prefix="model.head.params",
                                                        file="exp.yaml"),
        "model.fusion.params.lanez": lambda: validate_params(CascadeHeadParams, {"lanez": 2}, "model.fusion.params"),
        "planner.params.lanez": lambda: Planner.from_config({"lanez": 2}, file="exp.yaml"),
        "lanez": lambda: parse_block(GeneratorConfig, {"lanez": 2}),
    }
    for key, call in sites.items():
        with pytest.raises(UserError) as err:
            call()
        assert err.value.key == key and err.value.value == "lanez", key
        assert "unknown key" in str(err.value) and len(err.value.allowed) > 3, key
    assert "lanes" in WorldConfig.model_fields and "did you mean 'lanes'?" in _error(
        lambda: WorldConfig.parse({"lanez": 2}))
    with pytest.raises(UserError) as err:
        parse_block(GeneratorConfig, {"scenes": 0, "preset": "tiny"}, key="data", file="exp.yaml")
    assert err.value.key == "data.scenes" and err.value.value == 0 and err.value.file == "exp.yaml"
    with pytest.raises(UserError) as err:
        parse_block(GeneratorConfig, {"preset": "huge"})
    assert err.value.key == "preset" and err.value.allowed == ["tiny", "small", "paper"]


def _error(call) -> str:
    with pytest.raises(UserError) as err:
        call()
    return str(err.value)

"""The released code's choices as opt-in params (the `official` profile): each does what it says,
and each default is today's behaviour."""

from __future__ import annotations

import pytest
import torch

from gfexp.data.contract import Features, Preset, Targets, random_sample
from gfexp.errors import UserError
from gfexp.models.backbones import build_backbone
from gfexp.models.fusion import build_fusion
from gfexp.models.heads.bev_map import MapLossParams, block_map_loss, build_map_head, map_loss
from gfexp.models.losses import lovasz_softmax
from gfexp.models.repr import ReprSpec

TINY = Preset.get("tiny")
SMALL = dict(num_gaussians=64, dim=32, num_blocks=2, num_heads=4)


def gaussian(seed: int = 0, **knobs):
    torch.manual_seed(seed)
    ib = build_backbone("tiny_cnn", {}, in_chans=3, key="model.image_backbone")
    lb = build_backbone("tiny_cnn", {}, in_chans=1, key="model.lidar_backbone")
    return build_fusion("gaussian", {**SMALL, **knobs}, image=ib.spec(), lidar=lb.spec(), preset=TINY), ib, lb


def batch(n: int = 2) -> Features:
    return Features.collate([random_sample(TINY, seed=i, token=f"s{i}")[0] for i in range(n)])


def test_back_gaussians_lie_behind_in_the_middle_half_the_rest_in_front():
    fusion, *_ = gaussian(back_gaussians=16)
    means = fusion.anchor_means.detach()
    front, back = means[:48], means[48:]
    assert (front[:, 0] >= 0).all() and (front[:, 0] <= 32).all() and front[:, 1].abs().max() > 16
    assert (back[:, 0] <= 0).all() and (back[:, 0] >= -32).all() and (back[:, 1].abs() <= 16).all()
    default, *_ = gaussian()
    assert (default.anchor_means[:, 0] < 0).sum() > 16  # uniform over the square by default


def test_fixed_means_are_a_buffer_under_the_same_key_and_middle_scales_are_equal():
    learned, *_ = gaussian()
    fixed, *_ = gaussian(learned_means=False, init_scales="middle")
    names = {n for n, _ in fixed.named_parameters()}
    assert "anchor_means" not in names and "anchor_means" in fixed.state_dict()
    assert set(learned.state_dict()) == set(fixed.state_dict())
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert count(learned) - count(fixed) == 64 * 2
    g = fixed._initial(1)
    lo, hi = fixed.p.scale_range
    assert torch.allclose(g.scales, torch.full_like(g.scales, (lo + hi) / 2))
    assert learned._initial(1).scales.std() > 0.1  # random by default


def test_no_opacity_gives_every_gaussian_opacity_one():
    feats = batch()
    for knobs, expect_one in (({"predict_opacity": False}, True), ({}, False)):
        fusion, ib, lb = gaussian(**knobs)
        g = fusion(feats, ib, lb).gaussians
        assert torch.equal(g.opacity, torch.ones_like(g.opacity)) is expect_one


@pytest.mark.parametrize("keys", ["lidar", "explicit"])
def test_implicit_branch_reads_the_explicit_gaussians_only_when_asked(keys):
    fusion, ib, lb = gaussian(num_blocks=1, implicit_keys=keys)
    assert hasattr(fusion, "point_memory") is (keys == "lidar")
    tokens = fusion(batch(), ib, lb).tokens
    implicit = tokens[..., SMALL["dim"]:].sum()  # [f_exp; f_imp]: the implicit half
    grad, = torch.autograd.grad(implicit, fusion.f_exp, allow_unused=True)
    reads_explicit = grad is not None and bool(grad.abs().sum() > 0)
    assert reads_explicit is (keys == "explicit")  # one block: otherwise only the LiDAR and images reach f_imp


@pytest.mark.parametrize("knobs, key", [
    ({"implicit_keys": "explicit", "explicit": False}, "implicit_keys"),
    ({"back_gaussians": 64}, "back_gaussians"),
    ({"back_gaussians": 8, "init_x_range": (0.0, 32.0)}, "init_x_range"),
])
def test_released_options_that_cannot_work_name_their_key(knobs, key):
    with pytest.raises(UserError) as err:
        gaussian(**knobs)
    assert err.value.key == f"model.fusion.params.{key}"


def test_implicit_keys_is_moot_without_the_implicit_branch():
    """A base that sets it still serves Table 4's rows that switch the implicit branch off."""
    fusion, ib, lb = gaussian(implicit_keys="explicit", implicit=False)
    assert fusion(batch(1), ib, lb).tokens.shape[-1] == SMALL["dim"]  # f_exp only


def test_lovasz_ignore_leaves_the_ignored_pixels_out():
    torch.manual_seed(0)
    probs = torch.rand(2, 7, 4, 5).softmax(1)
    labels = torch.randint(0, 7, (2, 4, 5))
    keep = labels != 0
    expect = lovasz_softmax(probs.permute(0, 2, 3, 1)[keep].T[None, :, :, None], labels[keep][None, :, None])
    assert torch.allclose(lovasz_softmax(probs, labels, ignore=0), expect)
    assert not torch.allclose(lovasz_softmax(probs, labels), expect)
    p = MapLossParams(lovasz_ignore_background=True)
    assert torch.allclose(map_loss(probs.log(), labels, p)["map_lovasz"], p.bev_weight / p.ce_weight * expect)


def test_block_decay_weighs_earlier_blocks_geometrically():
    torch.manual_seed(0)
    maps = [torch.rand(2, 7, 4, 5).softmax(1).log() for _ in range(3)]
    labels = torch.randint(0, 7, (2, 4, 5))
    p = MapLossParams(block_decay=0.1, ce_weight=1.0, lovasz_weight=0.1, bev_weight=1.0, class_balance=0.0)
    got = block_map_loss(maps[-1], maps[:-1], labels, p)
    each = [map_loss(m, labels, p) for m in maps]
    for key in ("map_ce", "map_lovasz"):  # the released running total: ((l0 x 0.1 + l1) x 0.1 + l2)
        assert torch.allclose(got[key], (each[0][key] * 0.1 + each[1][key]) * 0.1 + each[2][key])
    assert block_map_loss(maps[-1], [], labels, p) == map_loss(maps[-1], labels, p)


def test_block_decay_renders_every_block_and_only_when_asked():
    from gfexp.configbase import Component
    from gfexp.models.config import PlannerConfig
    from gfexp.models.planner import build_planner

    feats, targets = batch(), Targets.collate([random_sample(TINY, seed=i)[1] for i in range(2)])
    losses = {}
    for decay in (None, 0.5):
        torch.manual_seed(0)
        cfg = PlannerConfig(fusion=Component(name="gaussian", params=SMALL), head=Component(name="mlp"),
                            map_params={} if decay is None else {"block_decay": decay})
        planner = build_planner(cfg, TINY).train()
        out = planner(feats)
        assert len(out.bev_block_logits) == (0 if decay is None else SMALL["num_blocks"] - 1)
        losses[decay] = planner.loss(out, targets)["map_ce"]
    assert losses[0.5] > losses[None]  # the earlier block's CE is added on top
    spec = ReprSpec(dim=8, num_tokens=4, bev_channels=8, bev_hw=(4, 4))
    with pytest.raises(UserError) as err:
        build_map_head(spec, TINY, {"block_decay": 0.1})
    assert err.value.key == "model.map_params.block_decay"

"""Heads on a hand-built SceneRepr: shapes, gradients, the cascade's rules, Gaussian superposition
against a brute-force per-pixel evaluation of the paper's App. A formulas, config errors."""

import math

import numpy as np
import pytest
import torch

from gfexp.data.contract import Preset, collate, random_sample
from gfexp.errors import UserError
from gfexp.models.heads.agents import AgentHead, AgentHeadParams
from gfexp.models.heads.bev_map import (ConvMapHead, GaussianMapHead, MapLossParams, build_map_head,
                                        gaussian_superposition, map_loss, target_grid_centres)
from gfexp.models.heads.cascade import CascadeHead, default_anchors
from gfexp.models.repr import GaussianSet, ReprSpec, SceneRepr
from gfexp.registry import HEAD

TINY = Preset.get("tiny")
B, N, D = 2, 24, 16
SMALL = {"dim": 32, "num_heads": 4, "ffn_dim": 64}


def gaussians(b=B, p=N, seed=0) -> GaussianSet:
    g = torch.Generator().manual_seed(seed)
    angle = torch.rand(b, p, generator=g) * 2 * math.pi
    return GaussianSet(
        means=torch.stack([torch.rand(b, p, generator=g) * 32, torch.rand(b, p, generator=g) * 64 - 32], -1),
        scales=0.5 + 3 * torch.rand(b, p, 2, generator=g),
        rotations=torch.stack([angle.sin(), angle.cos()], -1),
        logits=torch.randn(b, p, 6, generator=g),
        opacity=0.05 + 0.9 * torch.rand(b, p, generator=g),
    )


def scene(seed=0, bev=True) -> SceneRepr:
    g = gaussians(seed=seed)
    for t in (g.means, g.scales, g.logits, g.opacity):
        t.requires_grad_(True)
    return SceneRepr(tokens=torch.randn(B, N, D, requires_grad=True), positions=g.means,
                     status=torch.randn(B, 8), gaussians=g,
                     bev=torch.randn(B, 8, 16, 16, requires_grad=True) if bev else None)


SPEC = ReprSpec(dim=D, num_tokens=N, bev_channels=8, bev_hw=(16, 16), num_gaussians=N, gaussian_classes=6)


def targets(b=B):
    return collate([random_sample(TINY, seed=i) for i in range(b)])[1]


@pytest.mark.parametrize("name,params", [("mlp", {**SMALL, "mlp_hidden": 64, "num_layers": 1}),
                                         ("cascade", {**SMALL, "top_m": 3}),
                                         ("cascade", {**SMALL, "top_m": 3, "ego": "status"}),
                                         ("cascade", {**SMALL, "top_m": 3, "ego": "none", "stages": 1})])
def test_planning_head_shapes_and_gradients(name, params):
    torch.manual_seed(0)
    head = HEAD.get(name).from_config(params, SPEC)
    r = scene()
    out = head(r)
    assert out.trajectory.shape == (B, 8, 3)
    assert out.trajectory[..., 2].abs().max() <= math.pi
    losses = head.loss(out, targets())
    total = sum(losses.values())
    assert torch.isfinite(total)
    total.backward()
    assert r.tokens.grad is not None and r.tokens.grad.abs().sum() > 0
    assert all(p.grad is not None for p in head.parameters())


def test_cascade_stages_anchors_and_inference_pick():
    torch.manual_seed(0)
    anchors = default_anchors(6)
    head = CascadeHead(SPEC, anchors=anchors, stages=3, top_m=2, **SMALL)
    out = head(scene())
    assert len(out.stages) == 3 and out.candidates.shape == (B, 6, 8, 3) and out.scores.shape == (B, 6)
    best = out.scores.argmax(-1)
    assert torch.equal(out.trajectory, out.candidates[torch.arange(B), best])
    # stage 1 refines the anchors: its xy is anchor + offset, so a zeroed regressor returns the anchors
    for stage in head.stages:
        torch.nn.init.zeros_(stage.reg[2].weight)
        torch.nn.init.zeros_(stage.reg[2].bias)
    out = head(scene())
    assert torch.allclose(out.stages[0][0][..., :2], anchors.expand(B, -1, -1, -1))


def test_cascade_positive_mode_is_nearest_anchor():
    anchors = default_anchors(20)
    head = CascadeHead(SPEC, anchors=anchors, top_m=2, **SMALL)
    gt = torch.zeros(3, 8, 3)
    gt[..., :2] = anchors[[4, 11, 17]] + 0.05
    assert head.positive_mode(gt).tolist() == [4, 11, 17]


def test_cascade_top_m_picks_nearest_tokens():
    stage = CascadeHead(SPEC, anchors=default_anchors(2), top_m=2, **SMALL).stages[0]
    positions = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]])
    mem = torch.arange(4.0)[None, :, None].expand(1, 4, 32)
    anchor = torch.full((1, 1, 8, 2), 0.0)
    anchor[..., 0] = 19.0  # every waypoint at x = 19: nearest tokens are 2 (x=20) then 1 (x=10)
    got = stage.gather_nearest(anchor, mem, positions)[0, :, 0]
    assert sorted(set(got.tolist())) == [1.0, 2.0] and got.shape == (16,)


def test_cascade_detach_switch_cuts_the_gradient_between_stages():
    torch.manual_seed(0)
    for detach in (True, False):
        head = CascadeHead(SPEC, anchors=default_anchors(4), stages=2, top_m=2,
                           detach_between_stages=detach, **SMALL)
        out = head(scene())
        out.stages[1][0].sum().backward()
        reached = head.stages[0].reg[2].weight.grad
        assert (reached is None or reached.abs().sum() == 0) == detach


def test_agent_head_boxes_and_loss():
    torch.manual_seed(0)
    head = AgentHead(SPEC, AgentHeadParams(dim=32, num_heads=4, ffn_dim=64, num_layers=1, mlp_hidden=64))
    boxes, logits = head(scene())
    assert boxes.shape == (B, 30, 5) and logits.shape == (B, 30)
    assert boxes[..., :2].abs().max() <= 32 and boxes[..., 2].abs().max() <= math.pi
    losses = head.loss(boxes, logits, targets())
    sum(losses.values()).backward()
    assert head.decoder.query.grad.abs().sum() > 0


def brute_force_map(g: GaussianSet, b: int, xy: np.ndarray, *, opacity_in_background=False) -> np.ndarray:
    """Paper App. A, Eqs. 8-10, one pixel at a time in float64 with explicit matrices."""
    out = np.zeros((len(xy), 7))
    means, scales = g.means[b].double().numpy(), g.scales[b].double().numpy()
    rot, c, a = g.rotations[b].double().numpy(), g.logits[b].double().numpy(), g.opacity[b].double().numpy()
    for q, x in enumerate(xy):
        num, den, pb = np.zeros(6), 0.0, 1.0
        for i in range(len(means)):
            s, co = rot[i]
            R = np.array([[co, -s], [s, co]])
            S = np.diag(scales[i])
            sigma = R @ S @ S.T @ R.T
            d = x - means[i]
            alpha = math.exp(-0.5 * d @ np.linalg.inv(sigma) @ d)
            dens = alpha / ((2 * math.pi) ** 1.5 * math.sqrt(np.linalg.det(sigma)))
            num += dens * a[i] * c[i]
            den += dens * a[i]
            pb *= 1 - (a[i] * alpha if opacity_in_background else alpha)
        o = num / den
        soft = np.exp(o - o.max()) / np.exp(o - o.max()).sum()
        out[q] = np.concatenate([[pb], (1 - pb) * soft])
    return out


@pytest.mark.parametrize("opacity_in_background", [False, True])
def test_gaussian_superposition_matches_brute_force(opacity_in_background):
    g = gaussians(b=1, p=6, seed=3)
    xy = target_grid_centres(TINY).reshape(-1, 2)[::37]  # 56 pixels spread over the grid
    got = gaussian_superposition(g, xy, chunk_pixels=17,
                                 opacity_in_background=opacity_in_background).exp()[0].T.double().numpy()
    want = brute_force_map(g, 0, xy.double().numpy(), opacity_in_background=opacity_in_background)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-6)
    np.testing.assert_allclose(got.sum(1), 1.0, atol=1e-5)


def test_gaussian_map_lands_on_the_right_cell():
    # one small Gaussian of class "vehicle" (contract class 5 = foreground index 4) at x=10.5, y=-4.5
    g = GaussianSet(means=torch.tensor([[[10.5, -4.5]]]), scales=torch.tensor([[[0.3, 0.3]]]),
                    rotations=torch.tensor([[[0.0, 1.0]]]), logits=torch.eye(6)[4][None, None] * 10,
                    opacity=torch.tensor([[0.9]]))
    head = GaussianMapHead(SPEC, TINY, MapLossParams())
    r = SceneRepr(tokens=torch.zeros(1, 1, D), positions=g.means, status=torch.zeros(1, 8), gaussians=g)
    probs = head(r).exp()[0]  # [7, 32, 64], 1 m cells
    assert probs.shape == (7, 32, 64)
    row, col = 10, 27  # x in [10, 11), y in [-5, -4): column (-5 + 32) / 1
    assert probs[5].argmax().item() == row * 64 + col
    assert probs[0, row, col] < 0.01 and probs[0, 0, 0] > 0.999


def test_gaussian_map_chunking_and_checkpointing_do_not_change_values_or_grads():
    g = gaussians(seed=1)
    xy = target_grid_centres(TINY).reshape(-1, 2)
    results = []
    for chunk, ckpt in ((100_000, False), (333, True)):
        means = g.means.clone().requires_grad_(True)
        gg = GaussianSet(means, g.scales, g.rotations, g.logits, g.opacity)
        out = gaussian_superposition(gg, xy, chunk_pixels=chunk, use_checkpoint=ckpt)
        out.sum().backward()
        results.append((out.detach(), means.grad))
    assert torch.allclose(results[0][0], results[1][0])
    # chunks change the order of the gradient's sums over pixels (entries up to ~1e3): equal to
    # float32 rounding of the largest entry, not of each (one machine gave 1.5324 against 1.5325)
    grad, chunked = results[0][1], results[1][1]
    torch.testing.assert_close(chunked, grad, rtol=1e-5, atol=1e-5 * grad.abs().max().item())


def test_conv_map_head_samples_the_exact_target_grid():
    head = ConvMapHead(SPEC, TINY, MapLossParams())
    # a dense grid whose value is the x (channel 0) and y (channel 1) of each cell centre
    h = 16
    xs = -32 + (torch.arange(h) + 0.5) * 4
    grid_xy = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), 0)[None]  # [1, 2, 16, 16] rows x, cols y
    sampled = torch.nn.functional.grid_sample(grid_xy, head.grid, align_corners=False)[0]
    centres = target_grid_centres(TINY).permute(2, 0, 1)
    inner = (centres[0] > 2) & (centres[0] < 30) & (centres[1].abs() < 30)  # away from the border clamp
    assert torch.allclose(sampled[:, inner], centres[:, inner], atol=1e-4)


def test_map_heads_by_backend_and_loss_gradients():
    assert isinstance(build_map_head(SPEC, TINY, {}), GaussianMapHead)
    dense = ReprSpec(dim=D, num_tokens=N, bev_channels=8, bev_hw=(16, 16))
    head = build_map_head(dense, TINY, {"hidden": 8})
    assert isinstance(head, ConvMapHead)
    r = scene()
    log_probs = head(r)
    assert log_probs.shape == (B, 7, 32, 64)
    losses = map_loss(log_probs, targets().bev_semantic, head.params)
    sum(losses.values()).backward()
    assert r.bev.grad.abs().sum() > 0


def test_head_config_errors_name_the_key():
    with pytest.raises(UserError) as e:
        HEAD.get("casade", key="model.head.name")
    assert "model.head.name" in str(e.value) and "cascade" in str(e.value)
    with pytest.raises(UserError) as e:
        HEAD.get("cascade").from_config({"stages": 0}, SPEC)
    assert e.value.key == "model.head.params.stages"
    with pytest.raises(UserError) as e:
        HEAD.get("cascade").from_config({"stage": 2}, SPEC)
    assert e.value.key == "model.head.params.stage" and "stages" in e.value.allowed
    with pytest.raises(UserError) as e:
        HEAD.get("cascade").from_config({"top_m": N + 1}, SPEC)
    assert e.value.key == "model.head.params.top_m"
    with pytest.raises(UserError) as e:
        build_map_head(SPEC, TINY, {"ce_weigth": 1.0})
    assert e.value.key == "model.map_params.ce_weigth"
    # validation only (no spec): keys relative to the params block, for config checks
    assert HEAD.get("mlp").from_config({"num_layers": 2}).num_layers == 2
    with pytest.raises(UserError) as e:
        HEAD.get("mlp").from_config({"num_layers": "x"})
    assert e.value.key == "num_layers"


def test_a_head_says_whether_it_uses_anchors_and_how_many():
    cascade = HEAD.get("cascade")
    # the default is the Params model's (CascadeHeadParams.num_anchors), not a number the trainer keeps
    assert cascade.anchor_count({}) == cascade.Params().num_anchors == 20
    assert cascade.anchor_count({"num_anchors": 7, "stages": 3}) == 7
    assert HEAD.get("mlp").anchor_count({"num_layers": 2}) is None
    with pytest.raises(UserError) as e:
        cascade.anchor_count({"num_anchors": 0}, file="exp.yaml")
    assert e.value.key == "model.head.params.num_anchors" and e.value.file == "exp.yaml"
    head = cascade.from_config({"num_anchors": 7}, SPEC)
    assert head.anchors.shape[0] == cascade.anchor_count({"num_anchors": 7})

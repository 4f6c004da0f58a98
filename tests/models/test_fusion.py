"""Fusion backends: one conformance suite run by every backend, then backend-specific behaviour."""

from __future__ import annotations

import pytest
import torch

from gfexp.data.contract import Features, Preset, random_sample
from gfexp.errors import UserError
from gfexp.models.backbones import build_backbone
from gfexp.models.fusion import build_fusion
from gfexp.registry import FUSION

TINY = Preset.get("tiny")

TINY_PARAMS = {  # as gfexp.models.fusion.TINY_PARAMS, with dropout off so the loss test is deterministic
    "flatten": dict(img_anchors=(2, 8), lidar_anchors=(4, 4), dim=32, bev_channels=16,
                    embd_pdrop=0.0, attn_pdrop=0.0, resid_pdrop=0.0),
    "bev": dict(dim=32, bev_size=16, num_layers=1, num_convs=1, token_stride=2, num_heads=4),
    "gaussian": dict(num_gaussians=64, dim=32, num_blocks=2, num_heads=4),
}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small tensors: one intra-op thread is as fast, and far faster when the CPUs are contended
    (OpenMP threads spin-wait for each other)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def batch(n: int = 2, seed: int = 0) -> Features:
    return Features.collate([random_sample(TINY, seed=seed + i, token=f"s{i}")[0] for i in range(n)])


def build(name: str, params: dict | None = None, seed: int = 0):
    torch.manual_seed(seed)
    ib = build_backbone("tiny_cnn", {}, in_chans=3, key="model.image_backbone")
    lb = build_backbone("tiny_cnn", {}, in_chans=1, key="model.lidar_backbone")
    fusion = build_fusion(name, TINY_PARAMS[name] if params is None else params, image=ib.spec(),
                          lidar=lb.spec(), preset=TINY)
    return fusion, ib, lb


def outputs(scene) -> list[torch.Tensor]:
    """Every tensor of a SceneRepr that a head could be trained on."""
    out = [scene.tokens, scene.positions]
    if scene.bev is not None:
        out.append(scene.bev)
    if scene.gaussians is not None:
        g = scene.gaussians
        out += [g.means, g.scales, g.rotations, g.logits, g.opacity]
    return out


@pytest.mark.parametrize("name", sorted(TINY_PARAMS))
class TestConformance:
    def test_registered(self, name):
        assert name in FUSION.names()

    def test_output_matches_spec(self, name):
        fusion, ib, lb = build(name)
        feats = batch(2)
        scene = fusion(feats, ib, lb)
        spec = fusion.spec()
        assert scene.tokens.shape == (2, spec.num_tokens, spec.dim)
        assert scene.positions.shape == (2, spec.num_tokens, 2)
        assert torch.equal(scene.status, feats.status)
        assert (scene.bev is None) == (spec.bev_channels is None)
        if scene.bev is not None:
            assert scene.bev.shape == (2, spec.bev_channels, *spec.bev_hw)
        assert (scene.gaussians is None) == (spec.num_gaussians is None)
        if scene.gaussians is not None:
            g = scene.gaussians
            assert g.means.shape == (2, spec.num_gaussians, 2)
            assert g.logits.shape == (2, spec.num_gaussians, spec.gaussian_classes)
        # Every token lies inside the LiDAR square the sensors cover.
        assert scene.positions.abs().max() <= 32.0

    def test_gradients_reach_every_parameter(self, name):
        fusion, ib, lb = build(name)
        scene = fusion(batch(2), ib, lb)
        sum(t.float().pow(2).mean() for t in outputs(scene)).backward()
        missing = [n for n, p in fusion.named_parameters() if p.grad is None]
        assert not missing
        assert all(torch.isfinite(p.grad).all() for p in fusion.parameters())
        assert ib.stem[0][0].weight.grad.abs().sum() > 0 and lb.stem[0][0].weight.grad.abs().sum() > 0

    def test_deterministic_for_a_seed(self, name):
        feats = batch(2)
        a = build(name, seed=3)
        b = build(name, seed=3)
        for m in (*a, *b):
            m.eval()
        with torch.no_grad():
            ta, tb = a[0](feats, a[1], a[2]).tokens, b[0](feats, b[1], b[2]).tokens
        torch.testing.assert_close(ta, tb)

    def test_empty_lidar_is_finite(self, name):
        fusion, ib, lb = build(name)
        feats = batch(2)
        feats.lidar_bev = torch.zeros_like(feats.lidar_bev)
        assert all(torch.isfinite(t).all() for t in outputs(fusion(feats, ib, lb)))

    def test_loss_decreases_on_a_fixed_batch(self, name):
        """Head-free loss: regress a fixed random target per sample from the mean-pooled tokens."""
        fusion, ib, lb = build(name)
        feats = batch(2)
        readout = torch.nn.Linear(fusion.spec().dim, 4)
        target = torch.randn(2, 4, generator=torch.Generator().manual_seed(1))
        params = [*fusion.parameters(), *ib.parameters(), *lb.parameters(), *readout.parameters()]
        opt = torch.optim.Adam(params, lr=3e-3)
        losses = []
        for _ in range(12):
            loss = (readout(fusion(feats, ib, lb).tokens.mean(1)) - target).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        assert losses[-1] < 0.5 * losses[0], losses

    def test_flop_counter_runs_under_no_grad(self, name):
        """The eval FLOP count runs the backend under no_grad inside FlopCounterMode."""
        from torch.utils.flop_counter import FlopCounterMode

        fusion, ib, lb = build(name)
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            fusion(batch(1), ib, lb)
        assert counter.get_total_flops() > 0

    def test_unknown_param_names_the_key(self, name):
        fusion, ib, lb = build(name)
        with pytest.raises(UserError, match=r"model\.fusion\.params\.no_such_knob"):
            build_fusion(name, {"no_such_knob": 1}, image=ib.spec(), lidar=lb.spec(), preset=TINY)


def test_unknown_backend_lists_the_valid_names():
    with pytest.raises(UserError) as err:
        build_fusion("bevformer", {}, image=None, lidar=None, preset=TINY)
    assert "model.fusion.name" in str(err.value)
    assert all(n in str(err.value) for n in ("bev", "flatten", "gaussian"))


@pytest.mark.parametrize("params, key", [
    (dict(explicit=False, implicit=False), "model.fusion.params.explicit"),
    (dict(num_gaussians=0), "model.fusion.params.num_gaussians"),
    (dict(point_levels=(0, 7)), "model.fusion.params.point_levels"),
    (dict(dim=30, num_heads=4), "model.fusion.params.dim"),
    (dict(z_min=3.0, z_max=1.0), "model.fusion.params.z_max"),
    (dict(scale_range=(0.0, 1.0)), "model.fusion.params.scale_range"),
])
def test_impossible_gaussian_settings_name_the_key(params, key):
    _, ib, lb = build("flatten")
    with pytest.raises(UserError, match=key.replace(".", r"\.")):
        build_fusion("gaussian", {**TINY_PARAMS["gaussian"], **params}, image=ib.spec(), lidar=lb.spec(),
                     preset=TINY)


def test_impossible_bev_and_flatten_settings_name_the_key():
    _, ib, lb = build("flatten")
    with pytest.raises(UserError, match=r"model\.fusion\.params\.token_stride"):
        build_fusion("bev", {**TINY_PARAMS["bev"], "token_stride": 3}, image=ib.spec(), lidar=lb.spec(), preset=TINY)
    with pytest.raises(UserError, match=r"model\.fusion\.params\.n_head"):
        build_fusion("flatten", {**TINY_PARAMS["flatten"], "n_head": 5}, image=ib.spec(), lidar=lb.spec(),
                     preset=TINY)


# ---- gaussian ------------------------------------------------------------------------------------


def test_gaussians_are_valid_and_kept_per_block():
    fusion, ib, lb = build("gaussian")
    scene = fusion(batch(2), ib, lb)
    g, p = scene.gaussians, fusion.p
    lo, hi = p.scale_range
    assert ((g.scales >= lo) & (g.scales <= hi)).all()
    torch.testing.assert_close(g.rotations.norm(dim=-1), torch.ones(2, p.num_gaussians))
    assert ((g.opacity > 0) & (g.opacity < 1)).all()
    means = scene.extras["gaussians/means"]
    assert means.shape == (2, p.num_blocks + 1, p.num_gaussians, 2)
    torch.testing.assert_close(means[:, -1], g.means.detach())
    step = (means[:, 1:] - means[:, :-1]).abs()
    assert step.max() <= p.mean_step + 1e-5 and step.max() > 0  # bounded residual mean update (Eq. 5)
    assert scene.tokens.shape[-1] == 2 * p.dim  # [f_exp; f_imp]


def test_branch_switches():
    exp_only, ib, lb = build("gaussian", {**TINY_PARAMS["gaussian"], "implicit": False})
    assert exp_only.spec().dim == 32 and exp_only(batch(1), ib, lb).tokens.shape[-1] == 32
    imp_only, ib, lb = build("gaussian", {**TINY_PARAMS["gaussian"], "explicit": False, "implicit_dim": 16})
    scene = imp_only(batch(1), ib, lb)
    assert scene.tokens.shape[-1] == 16
    # Without the explicit branch nothing refines the Gaussians: they stay at the learned anchors.
    means = scene.extras["gaussians/means"]
    torch.testing.assert_close(means[:, 0], means[:, -1])


def test_implicit_status_conditions_only_the_implicit_features_on_the_ego_state():
    feats = batch(1)
    faster = batch(1)
    faster.status = feats.status.clone()
    faster.status[:, 4] += 5.0  # 5 m/s more forward speed, same sensors
    dim = TINY_PARAMS["gaussian"]["dim"]
    for knobs, moves in (({}, False), ({"implicit_status": True}, True)):
        fusion, ib, lb = build("gaussian", {**TINY_PARAMS["gaussian"], **knobs})
        fusion.eval()
        with torch.no_grad():
            a, b = fusion(feats, ib, lb).tokens, fusion(faster, ib, lb).tokens
        torch.testing.assert_close(a[..., :dim], b[..., :dim])  # f_exp never reads the status
        assert bool((a[..., dim:] - b[..., dim:]).abs().max() > 1e-3) is moves
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    plain, with_status = (build("gaussian", {**TINY_PARAMS["gaussian"], **knobs})[0]
                          for knobs in ({}, {"implicit_status": True}))
    assert count(with_status) - count(plain) == 8 * dim + dim  # Linear(status 8 -> D)


def _behind_every_camera(feats: Features) -> Features:
    """lidar2img with depth = -z - 100: every pillar point is behind every camera."""
    m = torch.zeros(4, 4)
    m[0, 0] = m[1, 1] = 1.0
    m[2, 2], m[2, 3], m[3, 3] = -1.0, -100.0, 1.0
    feats.lidar2img = m.expand_as(feats.lidar2img).clone()
    return feats


def test_explicit_branch_sees_both_sensors_through_valid_projections_only():
    torch.manual_seed(0)
    fusion, ib, lb = build("gaussian", {**TINY_PARAMS["gaussian"], "implicit": False})
    for m in (fusion, ib, lb):
        m.eval()
    base = batch(1)
    other_cam = batch(1)
    other_cam.camera = torch.rand_like(base.camera)
    other_lidar = batch(1)
    other_lidar.lidar_bev = torch.roll(base.lidar_bev, 5, dims=-1)
    with torch.no_grad():
        tok = lambda f: fusion(f, ib, lb).tokens  # noqa: E731
        t0 = tok(base)
        assert not torch.allclose(t0, tok(other_cam))  # identity lidar2img: some points are in view
        assert not torch.allclose(t0, tok(other_lidar))
        hidden, hidden_cam = _behind_every_camera(batch(1)), _behind_every_camera(batch(1))
        hidden_cam.camera = other_cam.camera
        torch.testing.assert_close(tok(hidden), tok(hidden_cam))  # masked views contribute nothing


# ---- flatten and bev -----------------------------------------------------------------------------


def test_flatten_tokens_are_the_fused_lidar_cells():
    fusion, ib, lb = build("flatten")
    scene = fusion(batch(2), ib, lb)
    side = TINY.lidar_grid // 32  # the last LiDAR stage: 2 x 2 cells of 32 m
    assert scene.tokens.shape[1] == side * side
    torch.testing.assert_close(scene.positions[0], torch.tensor([[-16.0, -16.0], [-16.0, 16.0],
                                                                 [16.0, -16.0], [16.0, 16.0]]))
    assert scene.bev.shape[-2:] == (TINY.lidar_grid // 4,) * 2


def test_flatten_bridges_different_backbone_widths():
    """ResNet-18 images (64..512 channels) with a tiny_cnn LiDAR (16..64): 1x1 convs in and out."""
    torch.manual_seed(0)
    ib = build_backbone("resnet18", {}, in_chans=3, key="model.image_backbone")
    lb = build_backbone("tiny_cnn", {}, in_chans=1, key="model.lidar_backbone")
    fusion = build_fusion("flatten", TINY_PARAMS["flatten"], image=ib.spec(), lidar=lb.spec(), preset=TINY)
    scene = fusion(batch(1), ib, lb)
    assert scene.tokens.shape == (1, 4, 32) and torch.isfinite(scene.bev).all()
    scene.tokens.sum().backward()
    assert fusion.fusions[0].lidar_in.weight.grad.abs().sum() > 0


def test_bev_tokens_pool_the_grid():
    fusion, ib, lb = build("bev")
    scene = fusion(batch(1), ib, lb)
    pooled = torch.nn.functional.avg_pool2d(scene.bev, 2)
    torch.testing.assert_close(scene.tokens[0, :, :], pooled[0].flatten(1).T)
    # 16 x 16 queries of 4 m pooled by 2: 8 m token cells, centres from -28 m to 28 m
    assert scene.positions[0, 0].tolist() == [-28.0, -28.0] and scene.positions[0, -1].tolist() == [28.0, 28.0]


def test_flatten_stitches_the_views_into_one_transfuser_image():
    fusion, ib, lb = build("flatten")
    cam = batch(1).camera
    stitched = fusion._stitched_image(cam)
    assert stitched.shape == (1, 3, TINY.camera_hw[0], 4 * TINY.camera_hw[0])  # H x 4H, as 256 x 1024
    # l0 fills the left third, r0 the right third (order of the contract's views)
    h, w = TINY.camera_hw
    left = torch.nn.functional.interpolate(cam[:, 0], size=(h, stitched.shape[-1] // 3), mode="bilinear",
                                           align_corners=False)
    assert torch.allclose(stitched[..., 2:10], left[..., 2:10], atol=0.25)


def test_flatten_per_view_mode_matches_the_spec_too():
    fusion, ib, lb = build("flatten", {**TINY_PARAMS["flatten"], "stitch_aspect": None})
    scene = fusion(batch(2), ib, lb)
    assert scene.tokens.shape == (2, *[fusion.spec().num_tokens, fusion.spec().dim])
    assert torch.isfinite(scene.bev).all()

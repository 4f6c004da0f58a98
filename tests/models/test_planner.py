"""Planner = backbones + fusion + heads: every backend x head pair at the tiny preset, loss decrease
on a fixed batch for every backend, and config errors that name the key."""

import pytest
import torch

from gfexp.configbase import Component
from gfexp.data.contract import Preset, collate, random_sample
from gfexp.errors import UserError
from gfexp.models.config import PlannerConfig
from gfexp.models.planner import build_planner

TINY = Preset.get("tiny")
# Small widths so every pair runs in seconds on 2 CPU cores; the structure is the paper's.
FUSION_PARAMS = {
    "flatten": {"dim": 32, "n_layer": 1, "bev_channels": 16},
    "bev": {"dim": 16, "bev_size": 8, "num_layers": 1, "num_convs": 1, "token_stride": 2},
    "gaussian": {"num_gaussians": 32, "dim": 16, "num_blocks": 1},
}
HEAD_PARAMS = {
    "mlp": {"dim": 32, "num_heads": 4, "ffn_dim": 64, "num_layers": 1, "mlp_hidden": 64},
    "cascade": {"dim": 32, "num_heads": 4, "ffn_dim": 64, "top_m": 2, "num_anchors": 6},
}
AGENT_PARAMS = {"dim": 32, "num_heads": 4, "ffn_dim": 64, "num_layers": 1, "mlp_hidden": 64}


SMALL_CNN = Component(name="tiny_cnn", params={"width": 8})


def config(fusion: str, head: str, **kw) -> PlannerConfig:
    return PlannerConfig(image_backbone=SMALL_CNN, lidar_backbone=SMALL_CNN, fusion=Component(name=fusion, params=FUSION_PARAMS[fusion]),
                         head=Component(name=head, params=HEAD_PARAMS[head]), agent_params=AGENT_PARAMS,
                         map_params={"hidden": 8}, **kw)


@pytest.fixture(scope="module")
def batch():
    return collate([random_sample(TINY, seed=i) for i in range(2)])


@pytest.mark.parametrize("head", ["mlp", "cascade"])
@pytest.mark.parametrize("fusion", ["flatten", "bev", "gaussian"])
def test_every_backend_and_head_trains_and_infers(fusion, head, batch):
    feats, targs = batch
    torch.manual_seed(0)
    planner = build_planner(config(fusion, head, agent_head=True), TINY)
    out = planner(feats)
    assert out.trajectory.shape == (2, 8, 3)
    assert out.bev_logits.shape == (2, 7, *TINY.bev_hw)
    assert out.agent_boxes.shape == (2, 30, 5)
    losses = planner.loss(out, targs)
    assert {"map_ce", "map_lovasz", "agent_cls", "agent_box", "total"} <= set(losses)
    assert torch.isfinite(losses["total"])
    losses["total"].backward()
    for part in (planner.image_backbone, planner.lidar_backbone, planner.fusion, planner.head):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
    planner.eval()
    with torch.no_grad():
        inf = planner(feats)
    assert inf.bev_logits is None and inf.trajectory.shape == (2, 8, 3)  # map skipped at inference
    assert "map_ce" not in planner.loss(inf, targs)


@pytest.mark.parametrize("fusion", ["flatten", "bev", "gaussian"])
def test_loss_decreases_on_a_fixed_batch(fusion, batch):
    feats, targs = batch
    torch.manual_seed(0)
    planner = build_planner(config(fusion, "cascade"), TINY)
    opt = torch.optim.AdamW(planner.parameters(), lr=2e-3)
    totals = []
    for _ in range(8):
        loss = planner.loss(planner(feats), targs)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        totals.append(loss.item())
    assert totals[-1] < 0.95 * totals[0], totals


def test_param_groups_put_the_image_backbone_at_its_multiplier():
    planner = build_planner(config("gaussian", "mlp"), TINY)
    image, rest = planner.param_groups(6e-4, 0.5)
    assert image["lr"] == pytest.approx(3e-4) and rest["lr"] == pytest.approx(6e-4)
    n = sum(p.numel() for g in (image, rest) for p in g["params"])
    assert n == sum(p.numel() for p in planner.parameters())
    assert sum(p.numel() for p in image["params"]) == sum(p.numel() for p in planner.image_backbone.parameters())


@pytest.mark.parametrize("change,key", [
    ({"fusion": Component(name="gausian")}, "model.fusion.name"),
    ({"head": Component(name="diffusion")}, "model.head.name"),
    ({"head": Component(name="cascade", params={"top_m": 10_000})}, "model.head.params.top_m"),
    ({"head": Component(name="cascade", params={"stages": 0})}, "model.head.params.stages"),
    ({"agent_params": {"num_querys": 30}}, "model.agent_params.num_querys"),
    ({"map_head": False, "map_params": {"lovasz": 1.0}}, "model.map_params.lovasz"),
])
def test_config_errors_name_the_key(change, key):
    base = config("gaussian", "cascade").model_dump()
    base.update({k: (v.model_dump() if isinstance(v, Component) else v) for k, v in change.items()})
    if "fusion" in change:
        base["fusion"]["params"] = {}
    with pytest.raises(UserError) as e:
        build_planner(PlannerConfig(**base), TINY)
    assert e.value.key == key


def test_bench_params_rows_at_the_paper_sizes():
    from argparse import Namespace

    from gfexp.bench.params import run

    figs = {f.name: f for f in run(Namespace(preset="tiny", rows=["gaussian_explicit", "gaussian_full"]))}
    assert set(figs) == {"params/gaussian_explicit", "params/gaussian_full"}
    for f in figs.values():
        assert f.unit == "M" and abs(f.value - f.paper) / f.paper < 0.05, f
    # the cascade head and the implicit branch both add parameters, as in the paper's Table 4
    assert figs["params/gaussian_full"].value > figs["params/gaussian_explicit"].value + 4

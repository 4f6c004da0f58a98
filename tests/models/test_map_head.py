"""The conv map head and the map loss: batch class balancing and coordinate channels (issue 8)."""

import pytest
import torch

from gfexp.data.contract import NUM_BEV_CLASSES, Preset
from gfexp.eval.miou import ConfusionMatrix
from gfexp.models.heads.bev_map import ConvMapHead, MapLossParams, batch_class_weights, map_loss
from gfexp.models.repr import ReprSpec, SceneRepr

TINY = Preset.get("tiny")


def test_class_weights_are_inverse_frequency_powers_with_unit_mean_per_cell():
    labels = torch.tensor([0] * 80 + [1] * 16 + [5] * 4)
    w = batch_class_weights(labels, 0.5)
    freq = torch.tensor([0.8, 0.16, 0, 0, 0, 0.04, 0])
    assert w[[2, 3, 4, 6]].tolist() == [0, 0, 0, 0]  # absent classes
    assert float((w * freq).sum()) == pytest.approx(1.0)
    assert float(w[5] / w[0]) == pytest.approx((0.8 / 0.04) ** 0.5)
    assert batch_class_weights(labels, 0.0) is None


def test_balanced_loss_keeps_the_plain_ce_on_a_uniform_batch():
    labels = torch.arange(NUM_BEV_CLASSES).repeat(4, 2, 1)  # [4, 2, 7], every class equally often
    log_probs = torch.log_softmax(torch.randn(4, NUM_BEV_CLASSES, 2, NUM_BEV_CLASSES), 1)
    plain = map_loss(log_probs, labels, MapLossParams(class_balance=0.0))["map_ce"]
    balanced = map_loss(log_probs, labels, MapLossParams(class_balance=0.5))["map_ce"]
    assert float(balanced) == pytest.approx(float(plain), rel=1e-5)


def _fit_layout(position_frequencies: int, coord_channels: bool = True, steps: int = 200, lr: float = 1e-2,
                **knobs) -> dict[str, float]:
    """Train a conv head on an input that is the same for every sample, so only where a cell is can
    tell its class: road on the left half, walkway on the right, and a one-cell centreline."""
    torch.manual_seed(0)
    spec = ReprSpec(dim=8, num_tokens=1, bev_channels=4, bev_hw=(16, 16))
    head = ConvMapHead(spec, TINY, MapLossParams(hidden=16, position_frequencies=position_frequencies,
                                                     coord_channels=coord_channels, **knobs))
    hb, wb = TINY.bev_hw
    labels = torch.ones(2, hb, wb, dtype=torch.long)
    labels[:, :, : wb // 2] = 2
    labels[:, :, wb // 2 + 5] = 3  # 1 m wide, 4 m cells on the input grid
    repr_ = SceneRepr(tokens=torch.zeros(2, 1, 8), positions=torch.zeros(2, 1, 2), status=torch.zeros(2, 8),
                      bev=torch.ones(2, 4, 16, 16))
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    for _ in range(steps):
        loss = sum(map_loss(head(repr_), labels, head.params).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
    cm = ConfusionMatrix()
    cm.update(head(repr_).detach(), labels)
    iou = cm.iou()
    return {"walkway_road": float(iou[[1, 2]].mean()), "centerline": float(iou[3])}


def test_cell_positions_let_the_map_learn_the_layout_and_thin_lines():
    got = _fit_layout(position_frequencies=8)
    assert got["walkway_road"] > 0.95 and got["centerline"] > 0.9
    coarse = _fit_layout(position_frequencies=0)  # CoordConv on the 4 m grid, upsampled logits
    # at best two columns for the line's one (IoU 0.5): seen below 0.5 on one machine, 0.5 on another
    assert coarse["walkway_road"] > 0.9 and coarse["centerline"] <= 0.5
    blind = _fit_layout(position_frequencies=0, coord_channels=False)  # TransFuser's decoder
    assert blind["walkway_road"] < 0.8


def test_cell_prior_learns_the_layout_at_a_cpu_runs_learning_rate():
    """At lr 6e-4 (the small preset's) and 150 steps a plain bias could move ~0.1 logit; the gained
    per-cell prior draws the layout and the one-cell line, which the coarse grid cannot."""
    got = _fit_layout(position_frequencies=0, steps=150, lr=6e-4, cell_prior=True)
    assert got["walkway_road"] > 0.95 and got["centerline"] > 0.9
    assert _fit_layout(position_frequencies=0, steps=150, lr=6e-4)["centerline"] < 0.5


def test_cell_prior_renormalises_the_gaussian_map():
    from gfexp.models.heads.bev_map import GaussianMapHead
    from gfexp.models.repr import GaussianSet

    head = GaussianMapHead(ReprSpec(dim=8, num_tokens=1, num_gaussians=1, gaussian_classes=6), TINY,
                           MapLossParams(cell_prior=True))
    with torch.no_grad():
        head.prior.theta[3] = 1.0  # +10 logits for the centreline everywhere
    g = GaussianSet(means=torch.zeros(1, 1, 2), scales=torch.ones(1, 1, 2),
                    rotations=torch.tensor([[[0.0, 1.0]]]), logits=torch.tensor([[[2.0, 0, 0, 0, 0, 0]]]),
                    opacity=torch.full((1, 1), 0.5))
    out = head(SceneRepr(tokens=torch.zeros(1, 1, 8), positions=torch.zeros(1, 1, 2),
                         status=torch.zeros(1, 8), gaussians=g))
    assert torch.allclose(out.exp().sum(1), torch.ones(1, *TINY.bev_hw), atol=1e-5)
    pick = out.argmax(1)[0]
    centres = head.centres.reshape(*TINY.bev_hw, 2)
    near = centres.norm(dim=-1) < 2.0  # within 2 sigma of the Gaussian: the prior decides
    far = centres.norm(dim=-1) > 12.0  # exact App. A: background beyond doubt, whatever the prior
    assert near.any() and bool((pick[near] == 3).all())
    assert bool((pick[far] == 0).all())


def _objects_batch(g: torch.Generator, n: int = 4):
    """Road everywhere, a few 1-cell pedestrians and 3 x 6-cell vehicles at random cells of the tiny
    preset's target grid (1 m cells, as its LiDAR histogram's); the LiDAR sees each pedestrian's cell
    and only the near row (smallest x) of each vehicle, as a roof LiDAR sees a car's near side."""
    hb, wb = TINY.bev_hw
    g_side = TINY.lidar_grid
    labels = torch.ones(n, hb, wb, dtype=torch.long)
    lidar = torch.zeros(n, 1, g_side, g_side)
    fwd = lidar[:, 0, g_side // 2:]  # the target grid's cells (a view)
    for b in range(n):
        for _ in range(2):
            r, c = int(torch.randint(2, hb - 5, (1,), generator=g)), int(torch.randint(2, wb - 8, (1,), generator=g))
            labels[b, r:r + 3, c:c + 6] = 5
            fwd[b, r, c:c + 6] = 0.6
        for _ in range(3):
            r, c = int(torch.randint(0, hb, (1,), generator=g)), int(torch.randint(0, wb, (1,), generator=g))
            if labels[b, r, c] == 1:
                labels[b, r, c] = 6
                fwd[b, r, c] = 0.4
    return labels, lidar


def _fit_objects(lidar_refine: int, steps: int = 400, lr: float = 3e-3) -> dict[str, float]:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    spec = ReprSpec(dim=8, num_tokens=1, bev_channels=4, bev_hw=(16, 16))
    head = ConvMapHead(spec, TINY, MapLossParams(hidden=16, lidar_refine=lidar_refine))
    repr_ = SceneRepr(tokens=torch.zeros(4, 1, 8), positions=torch.zeros(4, 1, 2), status=torch.zeros(4, 8),
                      bev=torch.ones(4, 4, 16, 16))  # the coarse BEV knows nothing of the objects
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    for _ in range(steps):
        labels, lidar = _objects_batch(g)
        loss = sum(map_loss(head(repr_, lidar), labels, head.params).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
    cm = ConfusionMatrix()
    with torch.no_grad():
        for _ in range(4):
            labels, lidar = _objects_batch(g)
            cm.update(head(repr_, lidar), labels)
    iou = cm.iou()
    return {"vehicle": float(iou[5]), "pedestrian": float(iou[6])}


def test_lidar_refine_draws_one_cell_pedestrians_and_fills_vehicles_from_their_near_side():
    """Issue 8: at the small preset a pedestrian is 1-2 target cells and the dense BEV has 3-4 m of
    detail, so no trained map ever predicted one. The full-resolution refinement over the LiDAR
    cells draws them, and fills a vehicle's box from the row the LiDAR sees."""
    got = _fit_objects(lidar_refine=16)  # 1.0 / 0.96 when written
    assert got["vehicle"] > 0.9 and got["pedestrian"] > 0.8, got
    blind = _fit_objects(lidar_refine=0)  # the coarse head: logits upsampled from 4 m cells
    assert blind["vehicle"] < 0.2 and blind["pedestrian"] < 0.05, blind


def test_lidar_refine_draws_vehicles_and_pedestrians_at_a_small_preset_runs_budget():
    """At the small preset's lr 6e-4 and 228 steps. Fed the coarse logits instead of their
    probabilities, the convs drew nothing here at GAIN 1 (0.0) and 0.72 at GAIN 10; over the
    probabilities and the LiDAR cells alone at GAIN 10, vehicles 0.77 and pedestrians 0.0: the
    products p * l and GAIN 30 draw both."""
    got = _fit_objects(lidar_refine=16, steps=228, lr=6e-4)  # 0.98 / 0.21 when written
    assert got["vehicle"] > 0.9 and got["pedestrian"] > 0.1, got


def test_lidar_refine_starts_as_the_coarse_map_and_needs_the_histogram():
    spec = ReprSpec(dim=8, num_tokens=1, bev_channels=4, bev_hw=(16, 16))
    torch.manual_seed(0)
    coarse = ConvMapHead(spec, TINY, MapLossParams(hidden=16))
    torch.manual_seed(0)
    refined = ConvMapHead(spec, TINY, MapLossParams(hidden=16, lidar_refine=8))
    repr_ = SceneRepr(tokens=torch.zeros(2, 1, 8), positions=torch.zeros(2, 1, 2), status=torch.zeros(2, 8),
                      bev=torch.randn(2, 4, 16, 16))
    lidar = torch.rand(2, 1, TINY.lidar_grid, TINY.lidar_grid)
    assert torch.allclose(coarse(repr_), refined(repr_, lidar), atol=1e-6)
    with pytest.raises(ValueError, match="lidar_refine"):
        refined(repr_)


@pytest.mark.parametrize("fusion", [("gaussian", dict(num_gaussians=16, dim=32, num_blocks=1, num_heads=4)),
                                    ("bev", dict(dim=32, bev_size=8, num_layers=1, num_heads=4))])
def test_the_planner_hands_the_lidar_histogram_to_a_refined_map_head(fusion):
    from gfexp.configbase import Component
    from gfexp.data.contract import Features, Targets, random_sample
    from gfexp.models.config import PlannerConfig
    from gfexp.models.planner import build_planner

    samples = [random_sample(TINY, seed=i, token=f"s{i}") for i in range(2)]
    feats, targets = Features.collate([s[0] for s in samples]), Targets.collate([s[1] for s in samples])
    cfg = PlannerConfig(fusion=Component(name=fusion[0], params=fusion[1]), head=Component(name="mlp"),
                        map_params={"lidar_refine": 16, "cell_prior": True})
    planner = build_planner(cfg, TINY).train()
    out = planner(feats)
    assert out.bev_logits.shape == (2, NUM_BEV_CLASSES, *TINY.bev_hw)
    assert torch.allclose(out.bev_logits.exp().sum(1), torch.ones(2, *TINY.bev_hw), atol=1e-4)
    loss = planner.loss(out, targets)["total"]
    loss.backward()
    assert torch.isfinite(loss) and planner.map_head.refine.net[-1].weight.grad.abs().sum() > 0

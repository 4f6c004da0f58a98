"""The cascade head learns to pick the right anchor when the input determines it (issue 8).

A toy with no backbone: 12 anchors = 4 speeds x 3 turn directions; the ego status carries the speed
and the command one-hot the direction, so the anchor nearest the ground truth is a function of the
input alone. DiffusionDrive's focal loss (mean over B x K) collapses here onto a constant pick; the
default softmax loss with the direct status path reaches high top-1 agreement in a few hundred steps.
"""


import torch

from gfexp.data.contract import NUM_FUTURE_POSES, POSE_INTERVAL_S, STATUS_DIM, Targets
from gfexp.models.heads.cascade import CascadeHead
from gfexp.models.repr import ReprSpec, SceneRepr

SPEEDS = (2.0, 5.0, 8.0, 11.0)
YAW_RATES = (0.25, 0.0, -0.25)  # command left, straight, right
TOKENS, WIDTH = 16, 16


def toy_anchors() -> torch.Tensor:
    t = torch.arange(1, NUM_FUTURE_POSES + 1) * POSE_INTERVAL_S
    out = []
    for v in SPEEDS:
        for w in YAW_RATES:
            xy = (torch.stack([v * t, torch.zeros_like(t)], -1) if w == 0 else
                  torch.stack([v / w * torch.sin(w * t), v / w * (1 - torch.cos(w * t))], -1))
            out.append(xy)
    return torch.stack(out)


def toy_batch(anchors: torch.Tensor, b: int, g: torch.Generator):
    k = torch.randint(0, len(anchors), (b,), generator=g)
    speed, command = k // len(YAW_RATES), k % len(YAW_RATES)
    status = torch.zeros(b, STATUS_DIM)
    status[torch.arange(b), command] = 1.0
    status[:, 4] = torch.tensor(SPEEDS)[speed] + 0.3 * torch.randn(b, generator=g)
    gt = anchors[k] + 0.2 * torch.randn(b, NUM_FUTURE_POSES, 2, generator=g)
    gt = torch.cat([gt, torch.zeros(b, NUM_FUTURE_POSES, 1)], -1)
    tokens = torch.zeros(b, TOKENS, WIDTH)  # the scene holds nothing: only the status decides
    positions = torch.linspace(-30, 30, TOKENS)[None, :, None].expand(b, -1, 2)
    targets = Targets(trajectory=gt, bev_semantic=torch.zeros(b, 1, 1, dtype=torch.long),
                      agents=torch.zeros(b, 1, 5), agents_mask=torch.zeros(b, 1, dtype=torch.bool),
                      token=[""] * b)
    return SceneRepr(tokens=tokens, positions=positions, status=status), targets, k


def train_on(head, batch, steps: int) -> None:
    """`steps` AdamW steps (lr 1e-3) of `head`'s own loss on `batch(step) -> (repr, targets, ...)`,
    then eval mode: the toy training loop of every head-learning test."""
    opt = torch.optim.AdamW(head.parameters(), lr=1e-3, weight_decay=1e-4)
    for step in range(steps):
        repr_, targets, *_ = batch(step)
        loss = sum(head.loss(head(repr_), targets).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
    head.eval()


def fit_toy(head, anchors: torch.Tensor, steps: int, g: torch.Generator):
    """Train `head` on toy batches of 16 (AdamW at 1e-3); return a held-out batch of 256 and its output."""
    train_on(head, lambda _: toy_batch(anchors, 16, g), steps)
    with torch.no_grad():
        repr_, targets, _ = toy_batch(anchors, 256, g)
        return targets, head(repr_)


def train_toy(steps: int = 450, **knobs) -> float:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    anchors = toy_anchors()
    head = CascadeHead(ReprSpec(dim=WIDTH, num_tokens=TOKENS), anchors=anchors, dim=32, ffn_dim=64,
                       num_heads=4, ego_layers=1, **knobs)
    targets, out = fit_toy(head, anchors, steps, g)
    return float((out.scores.argmax(-1) == head.positive_mode(targets.trajectory)).float().mean())


def test_cascade_learns_the_anchor_from_its_input():
    assert train_toy() >= 0.9  # chance is 1/12


def test_diffusiondrive_focal_mean_collapses_on_the_same_toy():
    """The configuration gfexp used before issue 8: DD's focal loss, ego status only through the decoder."""
    assert train_toy(cls_loss="focal", cls_normalize="all", status_to_anchors=False) < 0.3


def test_positive_is_nearest_anchor_by_mean_l2():
    anchors = toy_anchors()
    head = CascadeHead(ReprSpec(dim=WIDTH, num_tokens=TOKENS), anchors=anchors, dim=32, ffn_dim=64, num_heads=4)
    gt = torch.cat([anchors[[3, 7]] + 0.1, torch.zeros(2, NUM_FUTURE_POSES, 1)], -1)
    assert head.positive_mode(gt).tolist() == [3, 7]

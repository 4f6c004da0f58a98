"""The mlp head learns a status-determined trajectory with `status_to_trajectory` and `xy_scale_m`
(issue 8).

A toy with no backbone, as tests/models/test_cascade_learning.py: the future is a constant-speed arc
whose speed is the ego status's and whose turn is the command's, and the scene tokens are empty, so a
planner can only get it from the status. The status token alone (TransFuser's path) leaves metres of
error after 600 steps (8.4 m against 1.0 m). Regressing raw metres is slow under Adam (each weight
moves about lr per step): with outputs in units of 10 m, 300 steps reach 1.2 m against 9.5 m; the direct MLP(status) path gets close to the noise.
With `status_rollout` the plan is an offset from the constant-velocity rollout of the status, so its
first pose continues the ego's motion before training (0.33 m off, the toy's noise) where the
regressed plan needs 150-300 steps (2.9 m untrained, 1.0 m after 50).
"""

import torch

from gfexp.models.heads.mlp import MLPHead
from gfexp.models.repr import ReprSpec, SceneRepr
from tests.models.test_cascade_learning import TOKENS, WIDTH, fit_toy, toy_anchors


def pose_errors_m(steps: int, **knobs) -> torch.Tensor:
    """[8] mean xy error of each future pose on a held-out toy batch after `steps` training steps."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    anchors = toy_anchors()
    head = MLPHead(ReprSpec(dim=WIDTH, num_tokens=TOKENS), dim=32, num_heads=4, ffn_dim=64,
                   num_layers=1, mlp_hidden=64, **knobs)
    targets, out = fit_toy(head, anchors, steps, g)
    return (out.trajectory[..., :2] - targets.trajectory[..., :2]).norm(dim=-1).mean(0)


def final_error_m(steps: int = 600, **knobs) -> float:
    return float(pose_errors_m(steps, **knobs)[-1])


def test_status_path_learns_the_speed():
    assert final_error_m(status_to_trajectory=True) < 1.5


def test_status_token_alone_does_not_at_this_budget():
    assert final_error_m(status_to_trajectory=False) > 2 * final_error_m(status_to_trajectory=True)


def test_output_scale_speeds_up_learning_raw_metres():
    fast = final_error_m(300, status_to_trajectory=True, xy_scale_m=10.0)
    assert fast < 2.0
    assert final_error_m(300, status_to_trajectory=True) > 3 * fast


def test_status_path_is_off_by_default_and_costs_a_small_mlp():
    spec = ReprSpec(dim=WIDTH, num_tokens=TOKENS)
    plain, direct = MLPHead(spec, dim=32), MLPHead(spec, dim=32, status_to_trajectory=True)
    extra = sum(p.numel() for p in direct.parameters()) - sum(p.numel() for p in plain.parameters())
    assert extra == (8 + 1) * 32 + (32 + 1) * 32


def test_status_rollout_is_the_constant_velocity_plan_before_training():
    head = MLPHead(ReprSpec(dim=WIDTH, num_tokens=TOKENS), dim=32, status_rollout=True)
    status = torch.zeros(2, 8)
    status[:, 1] = 1.0
    status[:, 4:6] = torch.tensor([[8.0, 0.0], [3.0, -1.0]])
    repr_ = SceneRepr(tokens=torch.randn(2, TOKENS, WIDTH), positions=torch.zeros(2, TOKENS, 2), status=status)
    plan = head(repr_).trajectory
    t = torch.arange(1, 9) * 0.5
    assert torch.equal(plan[1, :, 0], 3.0 * t) and torch.equal(plan[1, :, 1], -1.0 * t)
    assert torch.equal(plan[0, :, 1:], torch.zeros(8, 2))  # straight ahead, heading 0


def test_status_rollout_keeps_the_first_pose_on_the_ego_motion_early_in_training():
    knobs = {"status_to_trajectory": True, "xy_scale_m": 10.0}
    rollout, regressed = pose_errors_m(50, status_rollout=True, **knobs), pose_errors_m(50, **knobs)
    assert rollout[0] < 0.5  # 0.34 m when written: the toy's noise (0.2 m in the target, 0.3 m/s in v)
    assert regressed[0] > 2 * rollout[0]  # 1.04 m

"""`mlp` head: TransFuser's trajectory decoder (docs/reference.md §2.7-2.8).

One learned trajectory query cross-attends, through a transformer decoder, to the scene tokens plus
an ego-status token; an MLP maps the decoded query (plus, with `status_to_trajectory`, an MLP of the
status) to 8 poses (heading = tanh * pi); with `status_rollout`, its x, y are offsets from the
constant-velocity rollout of the ego's velocity. Loss: L1 on all 8 x 3 entries, weight 10.
"""

from __future__ import annotations

import torch
from pydantic import Field
from torch import nn

from gfexp.configbase import Strict, cite
from gfexp.data.contract import NUM_FUTURE_POSES, POSE_DIM, STATUS_DIM, Targets, future_pose_times
from gfexp.models.heads.base import Head, QueryDecoder, TokenMemory, mlp, poses_from_raw
from gfexp.models.losses import l1_loss
from gfexp.models.repr import PlannerOutput, ReprSpec, SceneRepr
from gfexp.registry import HEAD


TF = "NAVSIM transfuser_config.py"


class MLPHeadParams(Strict):
    """`model.head.params.*` of the `mlp` head; defaults are TransFuser's (each field's `source`)."""

    dim: int = Field(256, json_schema_extra=cite(f"TransFuser: tf_d_model ({TF})"))
    num_heads: int = Field(8, json_schema_extra=cite(f"TransFuser: tf_num_head ({TF})"))
    ffn_dim: int = Field(1024, json_schema_extra=cite(f"TransFuser: tf_d_ffn ({TF})"))
    num_layers: int = Field(3, json_schema_extra=cite(f"TransFuser: tf_num_layers ({TF})"))
    dropout: float = Field(0.0, json_schema_extra=cite(f"TransFuser: tf_dropout ({TF})"))
    mlp_hidden: int = Field(1024, json_schema_extra=cite(
        "TransFuser: trajectory MLP 256 -> 1024 -> 8 x 3 (transfuser_model.py TrajectoryHead)"))
    status_token: bool = Field(True, json_schema_extra=cite(
        "TransFuser: the status token is appended to the decoder keys (transfuser_model.py); the paper is silent "
        "for GaussianFusion"))
    token_pos_embed: bool = Field(True, json_schema_extra=cite(
        "gfexp guess: sinusoidal BEV position added to the keys, so every backend's tokens carry geometry"))
    # Add MLP(status) to the decoded query before the trajectory MLP. As in the cascade head
    # (status_to_anchors), the status token is one key among N, and a few hundred CPU steps did not
    # learn the speed through it: trained planners lost to the status-only ego-MLP on free driving
    # (issue 8). With it the head contains that baseline. Off by default: TransFuser has no such
    # path, and runs trained before it still load. Costs (8 + dim) x dim weights.
    status_to_trajectory: bool = Field(False, json_schema_extra=cite(
        "TransFuser: off, no such path; on is gfexp's issue-8 fix (the status MLP added to the decoded query)"))
    # Metres per unit of the trajectory MLP's x, y outputs. TransFuser regresses raw metres (1). Adam
    # moves each weight by about lr per step, so outputs of 40 m need thousands of steps; at 10 the
    # toy of tests/models/test_mlp_status.py gets 1.2 m final error in 300 steps, against 9.5 m at 1,
    # and trained planners at CPU budgets drove every scene at the training set's mean speed.
    xy_scale_m: float = Field(1.0, gt=0, json_schema_extra=cite(
        "TransFuser: raw metres (1); 10 is gfexp's issue-8 choice for CPU budgets"))
    # Plan as offsets from where the ego's current velocity would take it (v * t, ego frame). A plan
    # whose first 0.5 s breaks with the ego's motion fails history comfort (EPDMS's HC, weight 2 of
    # 16), and which seeds of the mlp rows did decided their spread (HC 19-62 %, issue 8). With the
    # rollout an untrained head already continues the motion, and the offsets it learns are the
    # expert's departures from constant velocity, small at the first poses.
    status_rollout: bool = Field(False, json_schema_extra=cite(
        "TransFuser: off, the MLP regresses the poses; on is gfexp's issue-8 choice"))
    trajectory_weight: float = Field(10.0, json_schema_extra=cite(f"TransFuser: trajectory_weight ({TF})"))


def constant_velocity_rollout(status: torch.Tensor) -> torch.Tensor:
    """[B, T, 2]: the ego-frame positions v * t at the future poses' times, v = status[:, 4:6].

    The velocity vector held, batched in torch; `gfexp.data.filter.constant_velocity_plan` is
    NAVSIM's constant-velocity agent instead (the speed |v| held along the ego's heading)."""
    t = future_pose_times(status.device, status.dtype)
    return status[:, None, 4:6] * t[None, :, None]


@HEAD.register("mlp")
class MLPHead(Head):
    """Transformer-decoder trajectory query + MLP (TransFuser)."""

    Params = MLPHeadParams

    def __init__(self, spec: ReprSpec, *, dim: int = 256, num_heads: int = 8, ffn_dim: int = 1024,
                 num_layers: int = 3, dropout: float = 0.0, mlp_hidden: int = 1024,
                 status_token: bool = True, token_pos_embed: bool = True,
                 status_to_trajectory: bool = False, xy_scale_m: float = 1.0,
                 status_rollout: bool = False, trajectory_weight: float = 10.0):
        super().__init__(spec)
        self.status_rollout = status_rollout
        self.trajectory_weight = trajectory_weight
        self.xy_scale_m = xy_scale_m
        self.memory = TokenMemory(spec.dim, dim, pos_embed=token_pos_embed)
        self.ego = QueryDecoder(dim, num_heads, ffn_dim, num_layers, dropout, status_token=status_token)
        self.status = mlp(STATUS_DIM, dim, dim) if status_to_trajectory else None
        self.traj = mlp(dim, mlp_hidden, NUM_FUTURE_POSES * POSE_DIM)
        if status_rollout:  # the untrained plan is the rollout itself, heading 0
            nn.init.zeros_(self.traj[-1].weight)
            nn.init.zeros_(self.traj[-1].bias)

    def forward(self, repr: SceneRepr) -> PlannerOutput:
        q = self.ego(self.memory(repr), repr.status)[:, 0]  # [B, dim]
        if self.status is not None:
            q = q + self.status(repr.status.to(q.dtype))
        raw = self.traj(q).view(-1, NUM_FUTURE_POSES, POSE_DIM)
        # in fp32 under autocast too: bf16 keeps 3 digits, 0.1-0.2 m at 20-40 m
        rollout = constant_velocity_rollout(repr.status.float()) if self.status_rollout else None
        return PlannerOutput(trajectory=poses_from_raw(raw, rollout, xy_scale=self.xy_scale_m))

    def loss(self, output: PlannerOutput, targets: Targets) -> dict[str, torch.Tensor]:
        return {"trajectory": self.trajectory_weight * l1_loss(output.trajectory.float(), targets.trajectory)}

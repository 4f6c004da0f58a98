"""`mlp` head: TransFuser's trajectory decoder (REFERENCE §2.7-2.8).

One learned trajectory query cross-attends, through a transformer decoder, to the scene tokens plus
an ego-status token; an MLP maps the decoded query to 8 poses (heading = tanh * pi). Loss: L1 on all
8 x 3 entries, weight 10.
"""

from __future__ import annotations

import torch

from gfexp.configbase import Strict
from gfexp.data.contract import NUM_FUTURE_POSES, POSE_DIM, Targets
from gfexp.models.heads.base import Head, QueryDecoder, TokenMemory, mlp, poses_from_raw
from gfexp.models.losses import l1_loss
from gfexp.models.repr import PlannerOutput, ReprSpec, SceneRepr
from gfexp.registry import HEAD


class MLPHeadParams(Strict):
    """`model.head.params.*` of the `mlp` head; defaults are TransFuser's (transfuser_config.py)."""

    dim: int = 256  # tf_d_model
    num_heads: int = 8  # tf_num_head
    ffn_dim: int = 1024  # tf_d_ffn
    num_layers: int = 3  # tf_num_layers
    dropout: float = 0.0  # tf_dropout
    mlp_hidden: int = 1024  # trajectory MLP 256 -> 1024 -> 8*3
    status_token: bool = True  # UNVERIFIED for GaussianFusion; TransFuser appends it to the keys
    token_pos_embed: bool = True  # UNVERIFIED: sinusoidal BEV position added to the keys
    trajectory_weight: float = 10.0  # TransFuser's L1 weight


@HEAD.register("mlp")
class MLPHead(Head):
    """Transformer-decoder trajectory query + MLP (TransFuser)."""

    Params = MLPHeadParams

    def __init__(self, spec: ReprSpec, *, dim: int = 256, num_heads: int = 8, ffn_dim: int = 1024,
                 num_layers: int = 3, dropout: float = 0.0, mlp_hidden: int = 1024,
                 status_token: bool = True, token_pos_embed: bool = True,
                 trajectory_weight: float = 10.0):
        super().__init__(spec)
        self.trajectory_weight = trajectory_weight
        self.memory = TokenMemory(spec.dim, dim, pos_embed=token_pos_embed)
        self.ego = QueryDecoder(dim, num_heads, ffn_dim, num_layers, dropout, status_token=status_token)
        self.traj = mlp(dim, mlp_hidden, NUM_FUTURE_POSES * POSE_DIM)

    def forward(self, repr: SceneRepr) -> PlannerOutput:
        q = self.ego(self.memory(repr), repr.status)  # [B, 1, dim]
        raw = self.traj(q[:, 0]).view(-1, NUM_FUTURE_POSES, POSE_DIM)
        return PlannerOutput(trajectory=poses_from_raw(raw))

    def loss(self, output: PlannerOutput, targets: Targets) -> dict[str, torch.Tensor]:
        return {"trajectory": self.trajectory_weight * l1_loss(output.trajectory.float(), targets.trajectory)}

"""`cascade` head: anchor-based cascade planning (paper Sec. 3.3, Eqs. 6-7; docs/reference.md §1.5-1.6).

Per stage, for every anchor trajectory A [T, 2]:

    F_query = Embedding(A) (+ ego query + MLP(status))           Eq. 6
    F_A = CrossAttn(F_query, tokens nearest to A's waypoints)     Eq. 6, "Gaussian spatial attention"
    F_o = CrossAttn(F_A, all tokens)                              Eq. 7, "Gaussian cross attention"
    tau = MLP(F_o) + A   (heading = tanh * pi), score = MLP(F_o)  Eq. 7
    A <- tau for the next stage

Tokens are the backend's (for the Gaussian backend: [f_exp; f_imp] at the Gaussian means), so the
head runs on every backend. Loss, summed over stages as DiffusionDrive's: positive = anchor nearest
to the ground truth, a classification loss on the K scores (weight 10), L1 on the positive's poses
(weight 8), x 12. The classification is a softmax cross-entropy by default; DiffusionDrive's sigmoid
focal loss (`cls_loss: focal`) collapses at CPU budgets onto one anchor for every input (see
`CascadeHeadParams.cls_loss` and docs/design.md). Inference: the last stage's best-scored candidate.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from gfexp.configbase import Strict, cite
from gfexp.data.contract import NUM_FUTURE_POSES, POSE_DIM, STATUS_DIM, Targets, future_pose_times
from gfexp.errors import UserError
from gfexp.models.heads.base import (Head, QueryDecoder, TokenMemory, mlp, poses_from_raw, sine_embed,
                                    status_encoder)
from gfexp.models.losses import l1_loss, sigmoid_focal_loss
from gfexp.models.repr import PlannerOutput, ReprSpec, SceneRepr
from gfexp.registry import HEAD


DD = "DiffusionDrive transfuser_config.py"  # docs/reference.md §1.6
LEFTOVER = "the released code has no cascade; its unused GaussianDeformableAttn (encoder/blocks.py@a6a3c89)"


class CascadeHeadParams(Strict):
    """`model.head.params.*` of the `cascade` head; each field's `source` says where its default
    comes from (docs/reference.md §1.5-1.6). The released code plans with proposals and a learned scorer
    instead (docs/official.md); where its unused cascade-like leftover differs, the source says so."""

    stages: int = Field(2, ge=1, json_schema_extra=cite("paper: §4.2, 2 cascade stages (App. C sweeps 1/2/3)"))
    num_anchors: int = Field(20, ge=1, json_schema_extra=cite(
        "paper: §4.2, 20 anchors following DiffusionDrive; used only when no anchor file is given"))
    dim: int = Field(256, json_schema_extra=cite(
        f"gfexp guess: query width = [f_exp; f_imp] at 128 + 128; {LEFTOVER} is as wide as the tokens"))
    num_heads: int = Field(8, json_schema_extra=cite("gfexp guess: 8 heads, as DiffusionDrive's decoder"))
    ffn_dim: int = Field(1024, json_schema_extra=cite(
        f"gfexp guess: FFN after the two attentions and the MLPs' hidden width, DiffusionDrive's 1024 ({DD}); "
        f"{LEFTOVER} uses 4 x width"))
    dropout: float = Field(0.0, json_schema_extra=cite(
        f"DiffusionDrive: tf_dropout 0 ({DD}); {LEFTOVER} uses 0.1"))
    top_m: int = Field(4, ge=1, json_schema_extra=cite(
        f"gfexp guess: nearest tokens per waypoint, Euclidean (paper §3.3 names top-m only; docs/reference.md §6); "
        f"{LEFTOVER} takes the top 8, Euclidean"))
    # What is added to every anchor query. "decoder": TransFuser's ego query decoded over the tokens
    # plus a status token (DiffusionDrive keeps that decoder and cross-attends to its ego query);
    # "status": Linear(status) only; "none". Default "decoder": it also matches Table 4's parameter
    # step from the mlp head to the cascade (+4.1M at the paper preset; see bench params).
    ego: Literal["decoder", "status", "none"] = Field("decoder", json_schema_extra=cite(
        "DiffusionDrive: the anchor queries attend to TransFuser's decoded ego query (transfuser_model_v2.py); "
        "the paper is silent (§3.3)"))
    ego_layers: int = Field(3, ge=1, json_schema_extra=cite(
        "TransFuser: 3 decoder layers of the 'decoder' ego query (tf_num_layers)"))
    # Also add MLP(status) to every anchor query. The "decoder" ego query reaches the status only
    # through one key among the N tokens, so the anchor scores could not learn from the ego speed at
    # CPU budgets (the collapse of issue 8); the direct path costs (8 + dim) x dim weights.
    status_to_anchors: bool = Field(True, json_schema_extra=cite(
        "gfexp: issue 8, the scores collapsed onto one anchor without a direct status path "
        "(tests/models/test_cascade_learning.py)"))
    detach_between_stages: bool = Field(True, json_schema_extra=cite(
        "DiffusionDrive: the next stage's anchor is the refined trajectory, detached (transfuser_model_v2.py)"))
    token_pos_embed: bool = Field(True, json_schema_extra=cite(
        "gfexp guess: sinusoidal BEV position added to the keys, so every backend's tokens carry geometry"))
    # The anchor scores' loss. "softmax": cross-entropy over the K scores against the anchor nearest
    # to the ground truth (gfexp's default). "focal": DD's sigmoid focal loss, exactly with
    # cls_normalize "all". Why not focal by default (issue 8): its mean over B x K entries makes the
    # score gradient 1/K as strong as one per sample, so the L1 term's noise dominates Adam's shared
    # statistics, and (1 - p)^gamma leaves the negatives unpushed until every score has risen to the
    # anchor frequencies; at CPU budgets the head then picks one anchor for every input.
    cls_loss: Literal["softmax", "focal"] = Field("softmax", json_schema_extra=cite(
        "gfexp: issue 8, softmax CE over the K scores; DiffusionDrive (the paper's loss, §3.3) is 'focal' "
        "(modules/multimodal_loss.py)"))
    cls_prior: float = Field(0.01, gt=0, lt=1, json_schema_extra=cite(
        "DiffusionDrive: the score bias starts at logit(0.01)"))
    focal_gamma: float = Field(2.0, json_schema_extra=cite("DiffusionDrive: gamma 2 (modules/multimodal_loss.py)"))
    focal_alpha: float = Field(0.25, json_schema_extra=cite("DiffusionDrive: alpha 0.25 (modules/multimodal_loss.py)"))
    # focal only: divide by B x K entries ("all", DD's mean) or by the B positives (RetinaNet's rule)
    cls_normalize: Literal["all", "positives"] = Field("all", json_schema_extra=cite(
        "DiffusionDrive: the focal loss's mean over B x K entries (modules/multimodal_loss.py)"))
    cls_weight: float = Field(10.0, json_schema_extra=cite(f"DiffusionDrive: trajectory_cls_weight ({DD})"))
    reg_weight: float = Field(8.0, json_schema_extra=cite(f"DiffusionDrive: trajectory_reg_weight ({DD})"))
    trajectory_weight: float = Field(12.0, json_schema_extra=cite(f"DiffusionDrive: trajectory_weight ({DD})"))


def default_anchors(k: int = 20) -> torch.Tensor:
    """A deterministic fan of constant-speed, constant-yaw-rate trajectories, [k, 8, 2].

    Stands in only where no dataset anchor file exists (parameter counts, unit tests); training
    passes the dataset's K-means anchors.
    """
    yaw_rates = torch.tensor([0.0, -0.15, 0.15, -0.3, 0.3])
    speeds = torch.linspace(1.0, 12.0, math.ceil(k / len(yaw_rates)))
    t = future_pose_times()
    out = []
    for v in speeds:
        for w in yaw_rates:
            if w == 0:
                xy = torch.stack([v * t, torch.zeros_like(t)], -1)
            else:
                xy = torch.stack([v / w * torch.sin(w * t), v / w * (1 - torch.cos(w * t))], -1)
            out.append(xy)
    return torch.stack(out[:k])


class CascadeStage(nn.Module):
    """One refinement stage: Eq. 6 (spatial attention) then Eq. 7 (global attention, offsets)."""

    def __init__(self, dim: int, num_heads: int, ffn_dim: int, top_m: int, dropout: float,
                 cls_prior: float = 0.01):
        super().__init__()
        self.top_m = top_m
        # Embedding(A): sinusoidal waypoints (64 per coordinate), Linear-ReLU-LN-Linear (DD's anchor encoder).
        self.embed = nn.Sequential(nn.Linear(NUM_FUTURE_POSES * 128, dim), nn.ReLU(inplace=True),
                                   nn.LayerNorm(dim), nn.Linear(dim, dim))
        self.spatial = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.cross = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.ffn = mlp(dim, ffn_dim, dim)
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(3))
        self.reg = mlp(dim, ffn_dim, NUM_FUTURE_POSES * POSE_DIM)
        self.cls = mlp(dim, dim, 1)
        nn.init.constant_(self.cls[2].bias, -math.log((1 - cls_prior) / cls_prior))  # focal-loss prior

    def gather_nearest(self, anchor: torch.Tensor, mem: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """Tokens nearest to each waypoint: anchor [B, K, T, 2] -> [B * K, T * m, dim]."""
        b, k, t, _ = anchor.shape
        n = positions.shape[1]
        dist = torch.cdist(anchor.reshape(b, k * t, 2).float(), positions.float())  # [B, K*T, N]
        idx = dist.topk(min(self.top_m, n), dim=-1, largest=False).indices  # [B, K*T, m]
        flat = (idx + torch.arange(b, device=idx.device)[:, None, None] * n).reshape(-1)
        return mem.reshape(b * n, -1)[flat].reshape(b * k, -1, mem.shape[-1])

    def forward(self, anchor: torch.Tensor, mem: torch.Tensor, positions: torch.Tensor,
                ego: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """anchor [B, K, T, 2], mem [B, N, dim], positions [B, N, 2], ego [B, dim] or None ->
        (candidates [B, K, T, 3], scores [B, K])."""
        b, k = anchor.shape[:2]
        q = self.embed(sine_embed(anchor, 64).flatten(-2).to(mem.dtype))  # [B, K, dim]
        if ego is not None:
            q = q + ego[:, None]
        near = self.gather_nearest(anchor, mem, positions)  # Eq. 6: G_A, m*T tokens per anchor
        f_a = self.spatial(q.reshape(b * k, 1, -1), near, near, need_weights=False)[0]
        q = self.norms[0](q + f_a.reshape(b, k, -1))
        f_o = self.cross(q, mem, mem, need_weights=False)[0]  # Eq. 7: attention over all tokens
        q = self.norms[1](q + f_o)
        q = self.norms[2](q + self.ffn(q))
        raw = self.reg(q).view(b, k, NUM_FUTURE_POSES, POSE_DIM)
        tau = poses_from_raw(raw, xy_offset=anchor.to(raw.dtype))  # Eq. 7: tau = MLP(F_o) + A
        return tau, self.cls(q)[..., 0]


@HEAD.register("cascade")
class CascadeHead(Head):
    """Cascade anchor refinement over the scene tokens (GaussianFusion's planning head)."""

    Params = CascadeHeadParams
    uses_anchors = True

    def __init__(self, spec: ReprSpec, *, anchors: torch.Tensor | None = None, **knobs):
        super().__init__(spec)
        p = self.p = CascadeHeadParams(**knobs)
        if p.top_m > spec.num_tokens:
            raise UserError(f"top_m exceeds the backend's {spec.num_tokens} tokens",
                            key="model.head.params.top_m", value=p.top_m)
        anchors = default_anchors(p.num_anchors) if anchors is None else torch.as_tensor(anchors).float()
        if anchors.ndim != 3 or anchors.shape[1:] != (NUM_FUTURE_POSES, 2):
            raise UserError(f"anchors must be [K, {NUM_FUTURE_POSES}, 2]", key="anchors",
                            value=tuple(anchors.shape))
        self.register_buffer("anchors", anchors.clone())  # frozen: saved with the weights, never trained
        self.memory = TokenMemory(spec.dim, p.dim, pos_embed=p.token_pos_embed)
        if p.ego == "decoder":
            self.ego = QueryDecoder(p.dim, p.num_heads, p.ffn_dim, p.ego_layers, p.dropout)
        elif p.ego == "status":
            self.ego = status_encoder(p.dim)
        else:
            self.ego = None
        # an MLP, not TransFuser's Linear: speed is a magnitude along one input direction, and the
        # LayerNorms after the query sum would normalise a linear image of it away
        self.status = mlp(STATUS_DIM, p.dim, p.dim) if p.status_to_anchors else None
        self.stages = nn.ModuleList(CascadeStage(p.dim, p.num_heads, p.ffn_dim, p.top_m, p.dropout, p.cls_prior)
                                    for _ in range(p.stages))

    def forward(self, repr: SceneRepr) -> PlannerOutput:
        mem = self.memory(repr)
        ego = self.ego_feature(mem, repr.status)
        anchor = self.anchors.expand(mem.shape[0], -1, -1, -1)
        stages = []
        for stage in self.stages:
            tau, score = stage(anchor, mem, repr.positions, ego)
            stages.append((tau, score))
            anchor = tau[..., :2].detach() if self.p.detach_between_stages else tau[..., :2]
        tau, score = stages[-1]
        best = score.argmax(dim=-1)
        traj = tau[torch.arange(tau.shape[0], device=tau.device), best]
        return PlannerOutput(trajectory=traj, candidates=tau, scores=score, stages=stages)

    def ego_feature(self, mem: torch.Tensor, status: torch.Tensor) -> torch.Tensor | None:
        """What every anchor query gets added: [B, dim], or None (`ego="none"`, no status path)."""
        status = status.to(mem.dtype)
        ego = None
        if self.p.ego == "decoder":
            ego = self.ego(mem, status)[:, 0]
        elif self.p.ego == "status":
            ego = self.ego(status)
        if self.status is not None:
            ego = self.status(status) if ego is None else ego + self.status(status)
        return ego

    def positive_mode(self, gt: torch.Tensor) -> torch.Tensor:
        """Index of the anchor nearest to the ground truth by mean L2 over the poses; gt [B, T, 3] -> [B]."""
        d = (gt[:, None, :, :2] - self.anchors[None].to(gt.dtype)).norm(dim=-1).mean(-1)  # [B, K]
        return d.argmin(dim=-1)

    def loss(self, output: PlannerOutput, targets: Targets) -> dict[str, torch.Tensor]:
        gt = targets.trajectory.float()
        pos = self.positive_mode(gt)
        rows = torch.arange(gt.shape[0], device=gt.device)
        onehot = F.one_hot(pos, self.anchors.shape[0]).float()
        p = self.p
        focal_scale = onehot.shape[1] if p.cls_normalize == "positives" else 1  # mean over B x K -> over B
        cls = reg = gt.new_zeros(())
        for tau, score in output.stages:  # summed over stages (DD forward_train)
            if p.cls_loss == "softmax":
                cls = cls + F.cross_entropy(score.float(), pos)
            else:
                focal = sigmoid_focal_loss(score.float(), onehot, gamma=p.focal_gamma, alpha=p.focal_alpha)
                cls = cls + focal_scale * focal
            reg = reg + l1_loss(tau[rows, pos].float(), gt)
        return {"trajectory_cls": p.trajectory_weight * p.cls_weight * cls,
                "trajectory_reg": p.trajectory_weight * p.reg_weight * reg}

"""`scorer` head: N trajectory proposals, each with predicted sub-scores, the best predicted one driven.

Hydra-MDP's scoring of a fixed vocabulary, and the released GaussianFusion code's learned
PDM-score predictor over refined proposals (docs/design.md, "The scorer head"):

    A_i            the train split's K-means vocabulary (gfexp.data.anchors), i = 1..N, headings
                   along the path (gfexp.eval.candidate_scores.with_headings)
    q_i            = Embed(A_i) + MLP(status) (+ e_i, a learned query per proposal when refined)
    F_i            = TransformerDecoder(q, tokens + status token)       self-attention among proposals,
                                                                        cross-attention to the scene
    T_i            = A_i ("vocabulary") or A_i + MLP(F_i) ("refined", heading = tanh * pi)
    s_i^m          = MLP(F_i)_m  logits of the sub-scores m (NC, DAC, DDC, TLC, TTC, EP, C, LK, HC)
                   and of the total (EPDMS) for `selection: learned`;  s_i^im = MLP(F_i) imitation logit

    L_m   = BCE(s^m, y^m)  mean over B x N, y^m = gfexp's scorer on T_i (offline cache or online)
    L_im  = -sum_i y_i^im log softmax(s^im)_i,  y^im = softmax_i(-||T_i - T_expert||^2 / temperature)
    L_reg = L1(T_nearest, T_expert) ("refined" only: the released min-over-proposals term)

    select  argmax_i  log EPDMS(sigmoid(s_i))  (+ w_im log softmax(s^im)_i)     `selection: epdms`
            argmax_i  log sigmoid(s_i^total)   (+ w_im log softmax(s^im)_i)     `selection: learned`

EPDMS(p) = prod_{NC, DAC, DDC, TLC} p . (sum_m w_m p_m) / sum_m w_m with the scorer's weights (EC,
which needs the plan of 0.5 s earlier, enters as 1; a sub-score not predicted enters as 1).
Targets come from a `ScoreSource` bound by `bind_data` (the trainer's hook) or set by a test.
"""

from __future__ import annotations

import math
from typing import Literal, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field, field_validator
from torch import nn

from gfexp.configbase import Strict, cite
from gfexp.data.contract import NUM_FUTURE_POSES, POSE_DIM, STATUS_DIM, Targets
from gfexp.errors import UserError
from gfexp.models.heads.base import Head, TokenMemory, mlp, poses_from_raw, sine_embed, status_encoder
from gfexp.models.heads.cascade import default_anchors
from gfexp.models.losses import l1_loss
from gfexp.models.repr import PlannerOutput, ReprSpec, SceneRepr
from gfexp.registry import HEAD

# The per-proposal sub-scores gfexp's scorer defines on one frame (gfexp.eval.pdm.CANDIDATE_METRICS;
# repeated here so building a head imports no scorer).
SUB_SCORES = ("nc", "dac", "ddc", "tlc", "ttc", "ep", "c", "lk", "hc")
MULTIPLIERS = ("nc", "dac", "ddc", "tlc")
EPDMS_WEIGHTS = {"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0, "ec": 2.0}  # ScorerConfig().epdms_weights
R_MODEL = "gaussianfusion_model.py@a6a3c89"
R_AGENT = "gaussianfusion_agent.py@1bdbbda"


class ScorerHeadParams(Strict):
    """`model.head.params.*` of the `scorer` head; each field's `source` says where its default comes from."""

    proposals: Literal["vocabulary", "refined"] = Field("vocabulary", json_schema_extra=cite(
        "gfexp: a fixed vocabulary scored offline once per dataset (Hydra-MDP), so a CPU step spends no time "
        f"in the scorer; the released code refines its proposals and scores them online ({R_AGENT} compute_score)"))
    num_proposals: int = Field(64, ge=2, le=4096, json_schema_extra=cite(
        f"released: 64 proposals x 8 waypoints = the 512 implicit Gaussians ({R_MODEL} _score_proposals); "
        "the vocabulary is the train split's K-means with this k (Hydra-MDP clusters 8192 on navtrain)"))
    sub_scores: tuple[str, ...] = Field(SUB_SCORES, min_length=1, json_schema_extra=cite(
        "gfexp: every EPDMS sub-score one frame defines (EC needs the previous frame); the released code "
        "predicts NC, DAC, EP, TTC, C and PDMS (score_module/scorer.py@a6a3c89), Hydra-MDP NC, DAC, EP, TTC, C"))
    selection: Literal["epdms", "learned"] = Field("epdms", json_schema_extra=cite(
        "Hydra-MDP: the proposal maximising the scorer's formula on the predicted sub-scores; the released "
        f"code picks the highest sigmoid of a learned PDMS logit ({R_MODEL} _compute_trajectory), 'learned'"))
    selection_imitation: float = Field(0.0, ge=0, json_schema_extra=cite(
        "gfexp: weight of log softmax(imitation) added to the selection score; Hydra-MDP weighs it in, the "
        f"released code has no imitation score ({R_MODEL} _compute_trajectory)"))
    dim: int = Field(256, ge=8, json_schema_extra=cite(f"released: tf_d_model 256 with ResNet34 ({R_MODEL} Scorer)"))
    num_heads: int = Field(8, ge=1, json_schema_extra=cite("released: 8 attention heads (gaussianfusion_config.py@1bdbbda)"))
    ffn_dim: int = Field(1024, ge=8, json_schema_extra=cite(
        "released: tf_d_ffn 1024, the score MLP's hidden width (score_module/scorer.py@a6a3c89)"))
    num_layers: int = Field(2, ge=1, json_schema_extra=cite(
        "gfexp guess: decoder layers over the scene tokens; the released proposals pass 4 implicit blocks"))
    dropout: float = Field(0.0, ge=0, lt=1, json_schema_extra=cite("released: dropout 0 (gaussianfusion_config.py@1bdbbda)"))
    token_pos_embed: bool = Field(True, json_schema_extra=cite(
        "gfexp guess: sinusoidal BEV position added to the keys, so every backend's tokens carry geometry"))
    status_to_proposals: bool = Field(True, json_schema_extra=cite(
        "gfexp: issue 8, a direct status path (as the cascade's status_to_anchors); the released implicit "
        f"queries start from Linear(ego status) ({R_MODEL} _ego_encoding)"))
    xy_scale_m: float = Field(1.0, gt=0, json_schema_extra=cite(
        "gfexp guess: metres per unit of the refinement offsets (refined only), as the cascade's raw offsets"))
    score_weight: float = Field(1.0, ge=0, json_schema_extra=cite(
        f"released: BCEWithLogitsLoss on the sub-scores, unit weight ({R_AGENT} score_loss)"))
    total_weight: float = Field(1.0, ge=0, json_schema_extra=cite(
        f"released: BCE on the total score, unit weight ({R_AGENT} score_loss final_score_loss); selection 'learned' only"))
    imitation_weight: float = Field(1.0, ge=0, json_schema_extra=cite(
        "Hydra-MDP: the imitation and the per-metric distillation terms are summed"))
    imitation_temperature: float = Field(1.0, gt=0, json_schema_extra=cite(
        "Hydra-MDP: imitation target softmax(-||T_i - T_expert||^2), squared L2 summed over the poses (m^2)"))
    reg_weight: float = Field(1.0, ge=0, json_schema_extra=cite(
        f"released: L2 of the proposal nearest to the expert, unit weight ({R_AGENT} gaussianfusion_loss); "
        "gfexp uses L1 as its other heads; refined only"))

    @field_validator("sub_scores")
    @classmethod
    def _known_sub_scores(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        bad = [s for s in value if s not in SUB_SCORES]
        if bad:
            raise ValueError(f"{bad[0]!r} is not a per-proposal sub-score; allowed: {', '.join(SUB_SCORES)} "
                             "(ec needs the plan of 0.5 s earlier)")
        if len(set(value)) != len(value):
            raise ValueError("a sub-score is listed twice")
        return value


def vocabulary_poses(anchors: torch.Tensor) -> torch.Tensor:
    """[K, 8, 2] anchors -> [K, 8, 3] plans with headings along the path (the poses the scorer sees)."""
    from gfexp.eval.candidate_scores import with_headings

    return torch.as_tensor(with_headings(anchors.detach().cpu().numpy()), dtype=torch.float32)


@HEAD.register("scorer")
class ScorerHead(Head):
    """Proposals + per-sub-score predictions (Hydra-MDP; the released GaussianFusion planner)."""

    Params = ScorerHeadParams
    uses_anchors = True
    vocabulary_key = "num_proposals"

    def __init__(self, spec: ReprSpec, *, anchors: torch.Tensor | None = None, **knobs):
        super().__init__(spec)
        p = self.p = ScorerHeadParams(**knobs)
        anchors = default_anchors(p.num_proposals) if anchors is None else torch.as_tensor(anchors).float()
        if anchors.ndim != 3 or anchors.shape[1:] != (NUM_FUTURE_POSES, 2):
            raise UserError(f"anchors must be [K, {NUM_FUTURE_POSES}, 2]", key="anchors", value=tuple(anchors.shape))
        self.register_buffer("anchors", anchors.clone())  # frozen: saved with the weights, never trained
        self.register_buffer("vocabulary", vocabulary_poses(anchors))  # [K, 8, 3]
        k = len(anchors)
        self.memory = TokenMemory(spec.dim, p.dim, pos_embed=p.token_pos_embed)
        self.embed = nn.Sequential(nn.Linear(NUM_FUTURE_POSES * 128, p.dim), nn.ReLU(inplace=True),
                                   nn.LayerNorm(p.dim), nn.Linear(p.dim, p.dim))
        self.query = nn.Parameter(torch.randn(1, k, p.dim) * 0.02) if p.proposals == "refined" else None
        # an MLP, not a Linear: the LayerNorms of the decoder would normalise a linear image of the speed away
        self.status = mlp(STATUS_DIM, p.dim, p.dim) if p.status_to_proposals else None
        self.status_token = status_encoder(p.dim)
        layer = nn.TransformerDecoderLayer(p.dim, p.num_heads, p.ffn_dim, p.dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, p.num_layers)
        self.total = p.selection == "learned"
        self.score = mlp(p.dim, p.ffn_dim, len(p.sub_scores) + int(self.total))
        self.imitation = mlp(p.dim, p.dim, 1)
        self.reg = mlp(p.dim, p.ffn_dim, NUM_FUTURE_POSES * POSE_DIM) if p.proposals == "refined" else None
        self.score_source = None  # a ScoreSource: bind_data or a test sets it
        self._scalars: dict[str, float] = {}

    # ---- forward ---------------------------------------------------------------------------

    def forward(self, repr: SceneRepr) -> PlannerOutput:
        mem = self.memory(repr)
        status = repr.status.to(mem.dtype)
        mem = torch.cat([mem, self.status_token(status)[:, None]], dim=1)
        b = mem.shape[0]
        q = self.embed(sine_embed(self.anchors, 64).flatten(-2).to(mem.dtype))[None].expand(b, -1, -1)
        if self.query is not None:
            q = q + self.query.to(mem.dtype)
        if self.status is not None:
            q = q + self.status(status)[:, None]
        f = self.decoder(q, mem)  # [B, K, dim]
        cands = self.candidates(f)
        logits = self.score(f)  # [B, K, M (+1)]
        sub = {name: logits[..., i] for i, name in enumerate(self.p.sub_scores)}
        if self.total:
            sub["epdms"] = logits[..., -1]
        sub["imitation"] = self.imitation(f)[..., 0]
        sel = self.selection_score(sub)
        traj = cands[torch.arange(b, device=cands.device), sel.argmax(-1)]
        return PlannerOutput(trajectory=traj, candidates=cands, scores=sel, sub_scores=sub)

    def candidates(self, f: torch.Tensor) -> torch.Tensor:
        """[B, K, 8, 3]: the vocabulary itself, or the anchors plus the refinement offsets."""
        b, k = f.shape[:2]
        if self.reg is None:
            return self.vocabulary.to(f.dtype)[None].expand(b, -1, -1, -1)
        raw = self.reg(f).view(b, k, NUM_FUTURE_POSES, POSE_DIM)
        return poses_from_raw(raw, xy_offset=self.anchors.to(raw.dtype), xy_scale=self.p.xy_scale_m)

    def selection_score(self, sub: dict[str, torch.Tensor]) -> torch.Tensor:
        """[B, K] log-score each proposal is picked by (higher is better)."""
        if self.total:
            score = F.logsigmoid(sub["epdms"].float())
        else:
            prob = {name: torch.sigmoid(sub[name].float()) for name in self.p.sub_scores}
            score = torch.log(epdms_of(prob, sub["imitation"]).clamp_min(1e-6))
        if self.p.selection_imitation:
            score = score + self.p.selection_imitation * F.log_softmax(sub["imitation"].float(), -1)
        return score

    # ---- targets and loss --------------------------------------------------------------------

    def bind_data(self, datasets: Sequence, *, config=None, reference=None) -> None:
        """The trainer's hook: where this head's score targets come from, for the splits it trains and
        validates on (dataset folders with scene records). `config`/`reference`: the scorer's
        thresholds (default NAVSIM's, `ScorerConfig()`)."""
        from gfexp.eval.candidate_scores import OfflineScores, OnlineScores, record_lookup, vocabulary_scores

        folders = [d for d in datasets if hasattr(d, "record") and hasattr(d, "tokens")]
        if not folders:
            raise UserError("the scorer head scores its proposals on scene records: train on a dataset folder "
                            "(data: block), not an in-memory dataset", key="model.head.name", value="scorer")
        if self.reg is None:
            vocab = self.vocabulary.cpu().numpy()  # the trainer binds after moving the model to its device
            tables = [(d.tokens, vocabulary_scores(d, vocab, config=config, reference=reference)) for d in folders]
            self.score_source = OfflineScores(tables)
        else:
            self.score_source = OnlineScores(record_lookup(folders), config=config, reference=reference)

    def step_scalars(self) -> dict[str, float]:
        """Per-step figures for the curves: seconds the last loss spent getting score targets."""
        return dict(self._scalars)

    def targets_for(self, tokens: Sequence[str], candidates: torch.Tensor) -> dict[str, torch.Tensor]:
        """Score targets {column: [B, K]} of the batch's (detached) candidates."""
        from gfexp.eval.pdm import CANDIDATE_COLUMNS

        if self.score_source is None:
            raise UserError("the scorer head has no score targets: the trainer binds them (Head.bind_data)",
                            key="model.head.name", value="scorer")
        y = self.score_source(tokens, candidates.detach().float().cpu().numpy())
        self._scalars = {"score_targets_s": float(self.score_source.last_seconds)}
        y = torch.as_tensor(np.asarray(y), dtype=torch.float32, device=candidates.device)
        return {c: y[..., i] for i, c in enumerate(CANDIDATE_COLUMNS)}

    def loss(self, output: PlannerOutput, targets: Targets) -> dict[str, torch.Tensor]:
        p, sub = self.p, output.sub_scores
        y = self.targets_for(targets.token, output.candidates)
        terms = {f"score_{m}": p.score_weight * F.binary_cross_entropy_with_logits(sub[m].float(), y[m])
                 for m in p.sub_scores}
        if self.total:
            terms["score_total"] = p.total_weight * F.binary_cross_entropy_with_logits(sub["epdms"].float(), y["epdms"])
        gt = targets.trajectory.float()
        d2 = (output.candidates.detach()[..., :2].float() - gt[:, None, :, :2]).pow(2).sum((-1, -2))  # [B, K]
        soft = F.softmax(-d2 / p.imitation_temperature, dim=-1)
        terms["imitation"] = p.imitation_weight * -(soft * F.log_softmax(sub["imitation"].float(), -1)).sum(-1).mean()
        if self.reg is not None:
            rows = torch.arange(gt.shape[0], device=gt.device)
            terms["trajectory_reg"] = p.reg_weight * l1_loss(output.candidates[rows, d2.argmin(-1)].float(), gt)
        return terms


def epdms_of(prob: dict[str, torch.Tensor], like: torch.Tensor,
             weights: dict[str, float] = EPDMS_WEIGHTS) -> torch.Tensor:
    """EPDMS on (predicted) sub-scores in [0, 1], [B, K]; a sub-score not given counts as 1 (EC always)."""
    one = torch.ones_like(like, dtype=torch.float32)
    get = lambda m: prob.get(m, one)  # noqa: E731
    mult = math.prod(get(m) for m in MULTIPLIERS)
    return mult * sum(w * get(m) for m, w in weights.items()) / sum(weights.values())

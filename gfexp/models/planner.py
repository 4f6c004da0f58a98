"""`Planner` = image backbone + LiDAR backbone + fusion backend + heads, built from `PlannerConfig`.

    planner = build_planner(cfg.model, Preset.get("tiny"), anchors=dataset.anchors())
    out = planner(features)                 # PlannerOutput; the map is built only in training
    losses = planner.loss(out, targets)     # {"trajectory_cls": ..., "map_ce": ..., "total": ...}

The paper's ablation switches are config values (dotted keys a sweep sets):

| switch (paper)                 | key                                                     |
| ------------------------------ | ------------------------------------------------------- |
| fusion type (Table 6)          | `model.fusion.name`: flatten, bev, gaussian             |
| explicit / implicit fusion     | `model.fusion.params.explicit`, `.implicit` (gaussian)  |
| number of Gaussians (App. C)   | `model.fusion.params.num_gaussians`                     |
| encoder blocks (App. C)        | `model.fusion.params.num_blocks`                        |
| cascade planning (Table 4)     | `model.head.name`: cascade, or mlp (TransFuser's)       |
| cascade stages (App. C)        | `model.head.params.stages`                              |
| proposals + predicted scores   | `model.head.name`: scorer (released code, Hydra-MDP)     |
| agent prediction head          | `model.agent_head`                                      |
| map construction supervision   | `model.map_head` (+ `model.map_params.*` loss weights)  |
"""

from __future__ import annotations

import torch
from torch import nn

from gfexp.data.contract import Features, Preset, Targets
from gfexp.errors import UserError
from gfexp.models.backbones import Backbone, build_backbone
from gfexp.models.config import PlannerConfig
from gfexp.models.fusion.base import FusionBackend, build_fusion
from gfexp.models.heads.agents import AgentHead, AgentHeadParams
from gfexp.models.heads.base import Head, parse_params
from gfexp.models.heads.bev_map import GaussianMapHead, MapLossParams, block_map_loss, build_map_head
from gfexp.models.repr import PlannerOutput, ReprSpec
from gfexp.registry import HEAD


class Planner(nn.Module):
    """The end-to-end planner. Every part is a plain module; `build_planner` wires them from config.

    Args:
        image_backbone, lidar_backbone: multi-scale backbones, run by the fusion backend.
        fusion: the backend producing the `SceneRepr`.
        head: the planning head (`mlp`, `cascade` or `scorer`).
        agent_head: optional agent prediction head.
        map_head: optional map head (supervision only; skipped at inference).
    """

    def __init__(self, *, image_backbone: Backbone, lidar_backbone: Backbone, fusion: FusionBackend,
                 head: Head, agent_head: AgentHead | None = None, map_head: nn.Module | None = None):
        super().__init__()
        self.image_backbone, self.lidar_backbone = image_backbone, lidar_backbone
        self.fusion, self.head = fusion, head
        self.agent_head, self.map_head = agent_head, map_head

    def spec(self) -> ReprSpec:
        return self.fusion.spec()

    def forward(self, features: Features, *, build_map: bool | None = None) -> PlannerOutput:
        """Batched Features -> PlannerOutput. `build_map` defaults to `self.training`."""
        build_map = self.training if build_map is None else build_map
        scene = self.fusion(features, self.image_backbone, self.lidar_backbone)
        out = self.head(scene)
        if self.agent_head is not None:
            out.agent_boxes, out.agent_logits = self.agent_head(scene)
        if build_map and self.map_head is not None:
            lidar = features.lidar_bev  # read only with model.map_params.lidar_refine
            out.bev_logits = self.map_head(scene, lidar)  # log-probabilities: softmax(log p) = p
            if isinstance(self.map_head, GaussianMapHead):
                out.bev_probs = out.bev_logits.exp()
                out.bev_block_logits = self.map_head.earlier(scene, lidar)
        return out

    def loss(self, output: PlannerOutput, targets: Targets) -> dict[str, torch.Tensor]:
        """All weighted terms plus their sum under "total"; map terms only when the map was built."""
        terms = dict(self.head.loss(output, targets))
        if self.agent_head is not None and output.agent_boxes is not None:
            terms.update(self.agent_head.loss(output.agent_boxes, output.agent_logits, targets))
        if self.map_head is not None and output.bev_logits is not None:
            terms.update(block_map_loss(output.bev_logits, output.bev_block_logits, targets.bev_semantic,
                                        self.map_head.params))
        terms["total"] = torch.stack([t.float() for t in terms.values()]).sum()
        return terms

    def param_groups(self, lr: float, image_lr_mult: float) -> list[dict]:
        """AdamW groups: the image backbone at lr * image_lr_mult (DiffusionDrive's 0.5), the rest at lr."""
        image = list(self.image_backbone.parameters())
        ids = {id(p) for p in image}
        rest = [p for p in self.parameters() if id(p) not in ids]
        return [{"params": image, "lr": lr * image_lr_mult, "lr_mult": image_lr_mult},
                {"params": rest, "lr": lr, "lr_mult": 1.0}]


def build_head(cfg: PlannerConfig, spec: ReprSpec, *, anchors=None) -> Head:
    """The planning head named by `model.head.name` (unknown names list the registered ones)."""
    cls = HEAD.get(cfg.head.name, key="model.head.name")
    return cls.from_config(cfg.head.params, spec, anchors=anchors, prefix="model.head.params")


def build_planner(cfg: PlannerConfig, preset: Preset, *, anchors=None) -> Planner:
    """Build backbones, fusion and heads from the `model:` block; errors name the dotted key.

    Args:
        cfg: the `model:` block.
        preset: the data preset (sizes of the inputs and of the map target).
        anchors: [K, 8, 2] trajectory vocabulary for the cascade and scorer heads (the train split's
            K-means anchors); None gives a fixed fan, good for parameter counts and tests only.
    """
    image = build_backbone(cfg.image_backbone.name, cfg.image_backbone.params, in_chans=3,
                           key="model.image_backbone")
    lidar = build_backbone(cfg.lidar_backbone.name, cfg.lidar_backbone.params, in_chans=1,
                           key="model.lidar_backbone")
    fusion = build_fusion(cfg.fusion.name, cfg.fusion.params, image=image.spec(), lidar=lidar.spec(),
                          preset=preset, key="model.fusion")
    spec = fusion.spec()
    head = build_head(cfg, spec, anchors=anchors)
    agent_params = parse_params(AgentHeadParams, cfg.agent_params, prefix="model.agent_params")
    agent = AgentHead(spec, agent_params) if cfg.agent_head else None
    map_head = None
    if cfg.map_head:
        if spec.num_gaussians is None and spec.bev_channels is None:
            raise UserError(f"fusion '{cfg.fusion.name}' produces neither Gaussians nor a BEV grid, so "
                            "no map head can be built; set model.map_head: false", key="model.map_head",
                            value=True, allowed=[False])
        map_head = build_map_head(spec, preset, cfg.map_params)
    else:
        parse_params(MapLossParams, cfg.map_params, prefix="model.map_params")  # typos still fail
    return Planner(image_backbone=image, lidar_backbone=lidar, fusion=fusion, head=head,
                   agent_head=agent, map_head=map_head)


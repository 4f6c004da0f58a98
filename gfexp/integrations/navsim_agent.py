"""A gfexp planner as a NAVSIM agent: `GfexpAgent(checkpoint_path, device, postproc)`, usable by
NAVSIM's own `run_pdm_score.py` and `run_create_submission_pickle.py` (agent YAML:
`gfexp/integrations/gfexp_agent.yaml`, copied into navsim's
`planning/script/config/common/agent/`). This is the only gfexp module that imports navsim, and it
runs only inside an environment that has both (docs/navsim.md: NAVSIM pins Python 3.9 and gfexp
needs 3.10, so that environment is NAVSIM's with a newer Python, where navsim running is not
verified here; the submission export `gfexp navsim export` needs no navsim at all).

Its sensor config loads cam_l0, cam_f0, cam_r0 and lidar_pc at history index 3 (the current frame),
as TransFuser's; its feature builder turns an `AgentInput` into the contract's Features with the
`navsim` source's own feature code (`gfexp.data.sources.navsim.features.features`), so a scene
scored here sees exactly the tensors gfexp trained and evaluated on.
"""

from __future__ import annotations

from typing import Dict, List

import numpy as np
import torch
from navsim.agents.abstract_agent import AbstractAgent
from navsim.common.dataclasses import AgentInput, SensorConfig
from navsim.planning.training.abstract_feature_target_builder import AbstractFeatureBuilder
from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

from gfexp.data.contract import VIEWS, Features, Preset
from gfexp.data.sources.navsim import features as F
from gfexp.data.sources.navsim.formats import VIEW_CHANNEL

CURRENT = 3  # history index of the current frame (4 history frames)
FEATURE_KEYS = ("camera", "lidar2img", "lidar_bev", "status")


class GfexpFeatureBuilder(AbstractFeatureBuilder):
    """AgentInput -> {camera, lidar2img, lidar_bev, status} tensors of the contract at `preset`."""

    def __init__(self, preset: str):
        super().__init__()
        self._preset = Preset.get(preset)

    def get_unique_name(self) -> str:
        return f"gfexp_feature_{self._preset.name}"

    def compute_features(self, agent_input: AgentInput) -> Dict[str, torch.Tensor]:
        cams = agent_input.cameras[-1]
        status = agent_input.ego_statuses[-1]
        frame = {"token": "agent_input", "cams": {}, "driving_command": np.asarray(status.driving_command),
                 "ego_dynamic_state": np.r_[np.asarray(status.ego_velocity), np.asarray(status.ego_acceleration)]}
        images = {}
        for view in VIEWS:
            cam = getattr(cams, f"cam_{view}")
            images[view] = np.asarray(cam.image)
            frame["cams"][VIEW_CHANNEL[view]] = {"sensor2lidar_rotation": cam.sensor2lidar_rotation,
                                                 "sensor2lidar_translation": cam.sensor2lidar_translation,
                                                 "cam_intrinsic": cam.intrinsics}
        feats = F.features(frame, images, np.asarray(agent_input.lidars[-1].lidar_pc), self._preset)
        return {k: getattr(feats, k) for k in FEATURE_KEYS}


class GfexpAgent(AbstractAgent):
    """A trained gfexp run (its config.yaml beside checkpoint.pt) as a NAVSIM agent."""

    def __init__(self, checkpoint_path: str, device: str = "cpu", postproc: str | None = None,
                 config_path: str | None = None, trajectory_sampling: TrajectorySampling | None = None):
        super().__init__(trajectory_sampling or TrajectorySampling(time_horizon=4, interval_length=0.5),
                         requires_scene=False)
        from gfexp.eval.commands import resolve_target

        self._cfg, self._checkpoint, _ = resolve_target(str(checkpoint_path), config_path)
        self._device = torch.device(device)
        self._postproc_name = postproc
        self._planner = None
        self._postproc = None

    def name(self) -> str:
        return "gfexp_agent"

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig(cam_f0=[CURRENT], cam_l0=[CURRENT], cam_l1=False, cam_l2=False, cam_r0=[CURRENT],
                            cam_r1=False, cam_r2=False, cam_b0=False, lidar_pc=[CURRENT])

    def initialize(self) -> None:
        from gfexp.eval.commands import load_planner
        from gfexp.postproc.base import build_postproc

        self._planner = load_planner(self._cfg.model, self._checkpoint, Preset.get(self._cfg.data.preset), self._device)
        self._postproc = build_postproc(self._postproc_name or self._cfg.eval.postproc)

    def get_feature_builders(self) -> List[AbstractFeatureBuilder]:
        return [GfexpFeatureBuilder(self._cfg.data.preset)]

    def get_target_builders(self) -> list:
        return []  # trained with gfexp, not with NAVSIM's training loop

    def forward(self, features: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        if self._planner is None:
            self.initialize()
        batch = features["status"].shape[0]
        feats = Features(**{k: features[k] for k in FEATURE_KEYS}, token=[f"navsim-{i}" for i in range(batch)])
        with torch.no_grad():
            traj = self._planner(feats.to(self._device), build_map=False).trajectory
            if self._postproc is not None:
                traj = self._postproc(traj, feats.status.to(traj.device))
        return {"trajectory": traj.float().cpu()}

"""The NAVSIM agent wrapper, run with stand-in navsim / nuplan modules (navsim cannot be installed
beside gfexp): NAVSIM's own `compute_trajectory` path gives an (8, 3) float trajectory, and the
feature builder gives the navsim source's features for the same scene."""

import abc
import importlib
import sys
import types
from dataclasses import asdict, dataclass
from typing import List, Union

import numpy as np
import pytest
import torch

pytest.importorskip("pyogrio")


def _stand_ins() -> dict:
    """navsim's agent interface as in navsim 0a380a9 (agents/abstract_agent.py, common/dataclasses.py,
    planning/training/abstract_feature_target_builder.py) and nuplan's TrajectorySampling."""
    @dataclass
    class TrajectorySampling:
        num_poses: int = None
        time_horizon: float = None
        interval_length: float = None

        def __post_init__(self):
            if self.num_poses is None:
                self.num_poses = int(round(self.time_horizon / self.interval_length))

    @dataclass
    class Trajectory:
        poses: np.ndarray
        trajectory_sampling: TrajectorySampling = None

        def __post_init__(self):
            assert self.poses.ndim == 2 and self.poses.shape[1] == 3
            assert self.poses.shape[0] == self.trajectory_sampling.num_poses

    @dataclass
    class SensorConfig:
        cam_f0: Union[bool, List[int]]
        cam_l0: Union[bool, List[int]]
        cam_l1: Union[bool, List[int]]
        cam_l2: Union[bool, List[int]]
        cam_r0: Union[bool, List[int]]
        cam_r1: Union[bool, List[int]]
        cam_r2: Union[bool, List[int]]
        cam_b0: Union[bool, List[int]]
        lidar_pc: Union[bool, List[int]]

        def get_sensors_at_iteration(self, iteration):
            return [k for k, v in asdict(self).items() if v is True or (isinstance(v, list) and iteration in v)]

    @dataclass
    class Camera:
        image: np.ndarray = None
        sensor2lidar_rotation: np.ndarray = None
        sensor2lidar_translation: np.ndarray = None
        intrinsics: np.ndarray = None
        distortion: np.ndarray = None

    @dataclass
    class Cameras:
        cam_f0: Camera
        cam_l0: Camera
        cam_l1: Camera
        cam_l2: Camera
        cam_r0: Camera
        cam_r1: Camera
        cam_r2: Camera
        cam_b0: Camera

    @dataclass
    class Lidar:
        lidar_pc: np.ndarray = None

    @dataclass
    class EgoStatus:
        ego_pose: np.ndarray
        ego_velocity: np.ndarray
        ego_acceleration: np.ndarray
        driving_command: np.ndarray
        in_global_frame: bool = False

    @dataclass
    class AgentInput:
        ego_statuses: list
        cameras: list
        lidars: list

    class AbstractFeatureBuilder:
        def __init__(self):
            pass

    class AbstractTargetBuilder:
        def __init__(self):
            pass

    class AbstractAgent(torch.nn.Module, abc.ABC):
        def __init__(self, trajectory_sampling, requires_scene=False):
            super().__init__()
            self.requires_scene = requires_scene
            self._trajectory_sampling = trajectory_sampling

        def compute_trajectory(self, agent_input):  # NAVSIM's default, as in abstract_agent.py
            self.eval()
            features = {}
            for builder in self.get_feature_builders():
                features.update(builder.compute_features(agent_input))
            features = {k: v.unsqueeze(0) for k, v in features.items()}
            with torch.no_grad():
                poses = self.forward(features)["trajectory"].squeeze(0).numpy()
            return Trajectory(poses, self._trajectory_sampling)

    spec = {
        "navsim.common.dataclasses": dict(Trajectory=Trajectory, SensorConfig=SensorConfig, Camera=Camera,
                                          Cameras=Cameras, Lidar=Lidar, EgoStatus=EgoStatus, AgentInput=AgentInput),
        "navsim.agents.abstract_agent": dict(AbstractAgent=AbstractAgent),
        "navsim.planning.training.abstract_feature_target_builder": dict(
            AbstractFeatureBuilder=AbstractFeatureBuilder, AbstractTargetBuilder=AbstractTargetBuilder),
        "nuplan.planning.simulation.trajectory.trajectory_sampling": dict(TrajectorySampling=TrajectorySampling),
    }
    mods = {}
    for name, attrs in spec.items():
        parts = name.split(".")
        for k in range(1, len(parts) + 1):
            mods.setdefault(".".join(parts[:k]), types.ModuleType(".".join(parts[:k])))
        for attr, obj in attrs.items():
            setattr(mods[name], attr, obj)
    return mods


@pytest.fixture()
def navsim(monkeypatch):
    mods = _stand_ins()
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.delitem(sys.modules, "gfexp.integrations.navsim_agent", raising=False)
    yield mods, importlib.import_module("gfexp.integrations.navsim_agent")
    sys.modules.pop("gfexp.integrations.navsim_agent", None)


def test_the_agent_plans_8x3_through_navsims_compute_trajectory(navsim, tmp_path):
    import yaml

    from gfexp.config import load_experiment
    from gfexp.data.contract import Preset
    from gfexp.data.sources.navsim import formats
    from gfexp.data.sources.navsim.features import features
    from gfexp.data.sources.navsim.fixtures import write_fixture
    from gfexp.models.planner import build_planner

    mods, agent_mod = navsim
    run = tmp_path / "run"
    run.mkdir()
    raw = {"data": {"preset": "tiny"}, "model": {"fusion": {"name": "flatten"}, "head": {"name": "mlp"},
                                                 "map_head": False}}
    (run / "config.yaml").write_text(yaml.safe_dump(raw))
    cfg = load_experiment(run / "config.yaml")
    torch.save({"model": build_planner(cfg.model, Preset.get("tiny")).state_dict()}, run / "checkpoint.pt")

    fx = write_fixture(tmp_path / "fx", scenes=1, cache=False)
    frames = formats.load_log(sorted((fx.logs / "test").glob("*.pkl"))[0])
    current = frames[3]
    blobs = fx.sensor_blobs / "test"
    d = mods["navsim.common.dataclasses"]
    cams = {f"cam_{v}": d.Camera() for v in ("f0", "l0", "l1", "l2", "r0", "r1", "r2", "b0")}
    images = {}
    for v, ch in formats.VIEW_CHANNEL.items():
        c = current["cams"][ch]
        images[v] = formats.read_jpeg(blobs / c["data_path"])
        cams[f"cam_{v}"] = d.Camera(images[v], c["sensor2lidar_rotation"], c["sensor2lidar_translation"],
                                    c["cam_intrinsic"], c["distortion"])
    pc = formats.read_pcd((blobs / current["lidar_path"]).read_bytes())
    dyn = np.asarray(current["ego_dynamic_state"], dtype=np.float32)
    status = d.EgoStatus(np.zeros(3), dyn[:2], dyn[2:], np.asarray(current["driving_command"]))
    agent_input = d.AgentInput([status] * 4, [d.Cameras(**cams)] * 4, [d.Lidar(pc)] * 4)

    agent = agent_mod.GfexpAgent(str(run / "checkpoint.pt"), device="cpu")
    assert agent.name() == "gfexp_agent" and agent.requires_scene is False
    sc = agent.get_sensor_config()
    assert sorted(sc.get_sensors_at_iteration(3)) == ["cam_f0", "cam_l0", "cam_r0", "lidar_pc"]
    assert sc.get_sensors_at_iteration(2) == []
    agent.initialize()
    traj = agent.compute_trajectory(agent_input)
    assert traj.poses.shape == (8, 3) and traj.poses.dtype == np.float32 and np.isfinite(traj.poses).all()
    assert traj.trajectory_sampling.num_poses == 8

    built = agent.get_feature_builders()[0].compute_features(agent_input)
    want = features(current, images, pc, Preset.get("tiny"))  # the navsim source's own features
    for key in ("camera", "lidar2img", "lidar_bev", "status"):
        assert torch.equal(built[key], getattr(want, key)), key

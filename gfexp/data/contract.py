"""The data contract: what a planner may see (`Features`) and what it is trained on (`Targets`).

Dimensions used in the shape comments, defined once (values at the `paper` / `small` / `tiny` preset):

    B  batch                          (a single sample has no B)
    V  camera views                   3: l0 (left-front), f0 (front), r0 (right-front)
    H, W  camera image                256 x 448 / 128 x 224 / 64 x 112
    G  LiDAR BEV grid side            256 / 128 / 64 cells over x, y in [-32, 32] m (0.25 / 0.5 / 1.0 m)
    Hb, Wb  semantic BEV grid         128 x 256 / 64 x 128 / 32 x 64: x in [0, 32] m forward, y in [-32, 32] m
    T  future poses                   8 at 0.5 s (4 s), in the current ego (rear-axle) frame
    A  agent slots                    30 nearest vehicles

Inputs and labels are separate types, so a label cannot leak into the model's inputs, and every
field is a named attribute, so a misspelled key is an AttributeError, not a silent miss. A preset
is a config value (`Preset.get(name)`), never a code branch: the tiny preset keeps the semantics
(same metric ranges, same classes) with coarser cells.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np
import torch

from gfexp.errors import UserError

VIEWS = ("l0", "f0", "r0")
COMMANDS = ("left", "straight", "right", "unknown")  # one-hot order of status[0:4]

# Semantic BEV classes, drawn in this order (later over earlier), as NAVSIM's TransFuser target.
BEV_CLASSES = ("background", "road", "walkway", "centerline", "static_object", "vehicle", "pedestrian")
NUM_BEV_CLASSES = len(BEV_CLASSES)

LIDAR_RANGE_M = 32.0  # LiDAR BEV covers x, y in [-32, 32] m
BEV_RANGE_M = 32.0  # semantic BEV covers x in [0, 32], y in [-32, 32] m
LIDAR_SPLIT_HEIGHT_M = 0.2  # only points above this count in the LiDAR histogram
LIDAR_HIST_MAX = 5  # counts clipped at 5, then divided by 5
STATUS_DIM = 8  # command one-hot (4) + velocity (2) + acceleration (2), ego frame
POSE_DIM = 3  # x, y, heading
AGENT_DIM = 5  # x, y, heading, length, width
NUM_HISTORY_FRAMES = 4  # at 2 Hz, the last one is the current frame
NUM_FUTURE_POSES = 8  # at 2 Hz (0.5 s), 4 s
POSE_INTERVAL_S = 0.5
SIM_DT_S = 0.1  # the world is simulated at 10 Hz


def future_pose_times(device=None, dtype=torch.float32) -> torch.Tensor:
    """[NUM_FUTURE_POSES] seconds from now of the future poses: 0.5, 1.0, ..., 4.0."""
    return torch.arange(1, NUM_FUTURE_POSES + 1, device=device, dtype=dtype) * POSE_INTERVAL_S


@dataclass(frozen=True)
class Preset:
    """Sizes of one dataset preset. Metric ranges are shared by all presets; only cells change."""

    name: str
    camera_hw: tuple[int, int]  # (H, W) per view
    lidar_grid: int  # G
    bev_hw: tuple[int, int]  # (Hb, Wb)
    num_agents: int = 30
    lidar_beams: int = 32  # LiDAR rings
    lidar_azimuth_steps: int = 1024  # rays per ring

    @property
    def lidar_cell_m(self) -> float:
        return 2 * LIDAR_RANGE_M / self.lidar_grid

    @property
    def bev_cell_m(self) -> float:
        return BEV_RANGE_M / self.bev_hw[0]

    @classmethod
    def get(cls, name: str) -> "Preset":
        if name not in PRESETS:
            raise UserError("unknown preset", key="preset", value=name, allowed=sorted(PRESETS))
        return PRESETS[name]


PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", camera_hw=(256, 448), lidar_grid=256, bev_hw=(128, 256),
                    lidar_beams=32, lidar_azimuth_steps=1024),
    # Half the paper's resolution on every axis: with backbones of output stride 16 (instead of 32)
    # the last stages have the paper preset's sizes (8 x 8 LiDAR cells, 8 x 14 per view), so every
    # backend keeps its token grid; the CPU scale of the paper's tables (sweeps/base/small.yaml).
    "small": Preset("small", camera_hw=(128, 224), lidar_grid=128, bev_hw=(64, 128),
                    lidar_beams=32, lidar_azimuth_steps=512),
    "tiny": Preset("tiny", camera_hw=(64, 112), lidar_grid=64, bev_hw=(32, 64),
                   lidar_beams=16, lidar_azimuth_steps=256),
}


def _check(name: str, array, shape: Sequence[int], dtype_kind: str) -> None:
    got = tuple(array.shape)
    if got != tuple(shape):
        raise UserError(f"shape {got} does not match the contract {tuple(shape)}", key=name)
    kind = "f" if array.dtype.is_floating_point else ("i" if array.dtype != torch.bool else "b")
    if kind != dtype_kind:
        raise UserError(f"dtype {array.dtype} does not match the contract (kind '{dtype_kind}')", key=name)


class _Tensors:
    """Shared behaviour of Features and Targets: device moves, numpy export, shape checks."""

    def tensors(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "token"}

    def to(self, device, dtype: torch.dtype | None = None):
        moved = {}
        for name, t in self.tensors().items():
            t = t.to(device)
            moved[name] = t.to(dtype) if dtype is not None and t.is_floating_point() else t
        return type(self)(**moved, token=self.token)

    @property
    def batched(self) -> bool:
        return not isinstance(self.token, str)

    @classmethod
    def collate(cls, items: Sequence["_Tensors"]):
        """Stack single samples along a new batch dimension; tokens become a list."""
        names = [f.name for f in fields(cls) if f.name != "token"]
        stacked = {n: torch.stack([getattr(it, n) for it in items]) for n in names}
        return cls(**stacked, token=[it.token for it in items])

    def validate(self, preset: Preset) -> None:
        """Raise a UserError naming the key when a tensor breaks the contract at `preset`."""
        lead = (len(self.token),) if self.batched else ()
        for name, (shape, kind) in self.spec(preset).items():
            _check(name, getattr(self, name), lead + shape, kind)


@dataclass
class Features(_Tensors):
    """What the planner may see. Shapes for one sample; a batch adds a leading B."""

    camera: torch.Tensor  # [V, 3, H, W] float in [0, 1]
    lidar2img: torch.Tensor  # [V, 4, 4] float: ego-frame homogeneous point -> (u*d, v*d, d, 1) pixels
    lidar_bev: torch.Tensor  # [1, G, G] float in [0, 1], axes [channel, x-bin, y-bin]
    status: torch.Tensor  # [8] float: command one-hot (4), velocity (2), acceleration (2)
    token: str | list[str]

    @staticmethod
    def spec(p: Preset) -> dict[str, tuple[tuple[int, ...], str]]:
        h, w = p.camera_hw
        return {
            "camera": ((len(VIEWS), 3, h, w), "f"),
            "lidar2img": ((len(VIEWS), 4, 4), "f"),
            "lidar_bev": ((1, p.lidar_grid, p.lidar_grid), "f"),
            "status": ((STATUS_DIM,), "f"),
        }


@dataclass
class Targets(_Tensors):
    """Labels. Never passed to a model's forward at inference."""

    trajectory: torch.Tensor  # [T, 3] float: (x, y, heading) at 0.5 s steps, current ego frame
    bev_semantic: torch.Tensor  # [Hb, Wb] int64 in 0..6, rows x forward 0..32 m, cols y -32..32 m
    agents: torch.Tensor  # [A, 5] float: (x, y, heading, length, width), zero-padded
    agents_mask: torch.Tensor  # [A] bool: valid slots
    token: str | list[str]

    @staticmethod
    def spec(p: Preset) -> dict[str, tuple[tuple[int, ...], str]]:
        return {
            "trajectory": ((NUM_FUTURE_POSES, POSE_DIM), "f"),
            "bev_semantic": (tuple(p.bev_hw), "i"),
            "agents": ((p.num_agents, AGENT_DIM), "f"),
            "agents_mask": ((p.num_agents,), "b"),
        }


def collate(samples: Sequence[tuple[Features, Targets]]) -> tuple[Features, Targets]:
    """`torch.utils.data.DataLoader` collate_fn for (Features, Targets) pairs."""
    feats, targs = zip(*samples)
    return Features.collate(feats), Targets.collate(targs)


def random_sample(preset: Preset, *, seed: int = 0, token: str = "random") -> tuple[Features, Targets]:
    """A contract-shaped sample of random values: for model tests that need no world."""
    g = torch.Generator().manual_seed(seed)
    h, w = preset.camera_hw
    eye = torch.eye(4).repeat(len(VIEWS), 1, 1)
    status = torch.zeros(STATUS_DIM)
    status[1] = 1.0
    status[4] = 5.0
    n = preset.num_agents
    mask = torch.zeros(n, dtype=torch.bool)
    mask[: n // 3] = True
    t = future_pose_times()
    traj = torch.stack([5.0 * t, 0.1 * torch.randn(len(t), generator=g), torch.zeros_like(t)], -1)
    feats = Features(
        camera=torch.rand(len(VIEWS), 3, h, w, generator=g),
        lidar2img=eye,
        lidar_bev=(torch.rand(1, preset.lidar_grid, preset.lidar_grid, generator=g) > 0.9).float(),
        status=status,
        token=token,
    )
    targs = Targets(
        trajectory=traj,
        bev_semantic=torch.randint(0, NUM_BEV_CLASSES, preset.bev_hw, generator=g),
        agents=torch.randn(n, AGENT_DIM, generator=g) * mask[:, None],
        agents_mask=mask,
        token=token,
    )
    return feats, targs


def status_vector(command: int, velocity_xy, acceleration_xy) -> np.ndarray:
    """Build the 8-d status feature: one-hot command (COMMANDS order), then v and a in ego frame."""
    if not 0 <= command < len(COMMANDS):
        raise UserError("command index out of range", key="command", value=command,
                        allowed=range(len(COMMANDS)))
    out = np.zeros(STATUS_DIM, dtype=np.float32)
    out[command] = 1.0
    out[4:6] = velocity_xy
    out[6:8] = acceleration_xy
    return out


@dataclass(frozen=True)
class Grid:
    """A metric raster: `shape` cells of `cell` metres, cell (0, 0) has its corner at (x0, y0)."""

    x0: float
    y0: float
    cell: float
    shape: tuple[int, int]  # (nx, ny): axis 0 is x, axis 1 is y

    def index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices (i, j) of points [N, 2] and a mask of those inside the grid."""
        i = np.floor((xy[:, 0] - self.x0) / self.cell).astype(np.int64)
        j = np.floor((xy[:, 1] - self.y0) / self.cell).astype(np.int64)
        inside = (i >= 0) & (i < self.shape[0]) & (j >= 0) & (j < self.shape[1])
        return i, j, inside

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates along each axis: x [nx], y [ny]."""
        return (self.x0 + (np.arange(self.shape[0]) + 0.5) * self.cell,
                self.y0 + (np.arange(self.shape[1]) + 0.5) * self.cell)


def bev_grid(preset: Preset) -> Grid:
    """The semantic BEV target grid: x in [0, 32] m, y in [-32, 32] m."""
    return Grid(0.0, -BEV_RANGE_M, preset.bev_cell_m, tuple(preset.bev_hw))

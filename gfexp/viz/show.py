"""Look at one sample: the three cameras, the LiDAR BEV and the semantic BEV with the expert
trajectory, in one matplotlib figure saved to a file (Agg backend, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from gfexp.data.contract import BEV_CLASSES, BEV_RANGE_M, LIDAR_RANGE_M, VIEWS, Features, Targets  # noqa: E402

BEV_RGB = ["#ffffff", "#9a9a9a", "#d9c9a3", "#f2d43d", "#ff8c1a", "#2f5fd9", "#e0352b"]  # BEV_CLASSES order


def draw_sample(features: Features, targets: Targets, path: str | Path, *, record=None) -> Path:
    """Save a figure of one (unbatched) sample to `path` and return the path.

    Top row: cameras l0 | f0 | r0. Bottom row: LiDAR BEV (x up, y left, ego at the centre) and
    the semantic BEV (x up from the ego at the bottom edge, y left) with the expert trajectory.
    `record` (a SceneRecord) only adds its scenario name to the title.
    """
    fig = plt.figure(figsize=(13, 8), layout="constrained")
    grid = fig.add_gridspec(2, 3, height_ratios=[1, 1.6])
    cams = features.camera.numpy()
    for k, name in enumerate(VIEWS):
        ax = fig.add_subplot(grid[0, k])
        ax.imshow(np.clip(cams[k].transpose(1, 2, 0), 0, 1), interpolation="nearest")
        ax.set_title(f"camera {name}")
        ax.set_axis_off()
    _lidar_panel(fig.add_subplot(grid[1, 0]), features.lidar_bev.numpy()[0], targets)
    _semantic_panel(fig.add_subplot(grid[1, 1:]), targets)
    title = f"token {features.token}"
    if record is not None:
        title += f" ({record.scenario})"
    fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _lidar_panel(ax, hist: np.ndarray, targets: Targets) -> None:
    # Array axes are (x-bin, y-bin): rows go up the plot, columns along it, +y shown on the left.
    r = LIDAR_RANGE_M
    ax.imshow(hist, cmap="gray_r", vmin=0, vmax=1, origin="lower", extent=(-r, r, -r, r),
              interpolation="nearest")
    _trajectory(ax, targets)
    ax.set_xlim(r, -r)
    ax.set_title("LiDAR BEV (points > 0.2 m)")
    ax.set_xlabel("y (m, left is +)")
    ax.set_ylabel("x (m)")


def _semantic_panel(ax, targets: Targets) -> None:
    sem = targets.bev_semantic.numpy()  # [Hb, Wb]: rows x 0..32 m, columns y -32..32 m
    r = BEV_RANGE_M
    cmap = ListedColormap(BEV_RGB)
    ax.imshow(sem, cmap=cmap, vmin=-0.5, vmax=len(BEV_RGB) - 0.5, origin="lower",
              extent=(-r, r, 0, r), interpolation="nearest")
    _trajectory(ax, targets)
    mask = targets.agents_mask.numpy()
    for x, y, h, length, width in targets.agents.numpy()[mask]:
        ax.plot(y, x, "k+", ms=6)
    ax.set_xlim(r, -r)
    ax.set_ylim(0, r)
    ax.legend(handles=[Patch(color=c, label=n) for c, n in zip(BEV_RGB, BEV_CLASSES)] +
              [plt.Line2D([], [], color="m", marker="o", label="expert trajectory")],
              loc="upper left", fontsize=8, ncols=2)
    ax.set_title("semantic BEV (+: agent targets)")
    ax.set_xlabel("y (m, left is +)")
    ax.set_ylabel("x (m)")


def _trajectory(ax, targets: Targets) -> None:
    traj = targets.trajectory.numpy()
    ax.plot(np.r_[0, traj[:, 1]], np.r_[0, traj[:, 0]], "m-o", ms=3, lw=1.5)

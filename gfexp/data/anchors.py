"""The trajectory anchor vocabulary: K-means over a training split's future (x, y) poses.

DiffusionDrive's cascade anchors are K-means clusters of navtrain's 8-pose futures (20 x 8 x 2);
we cluster the synthetic train split the same way (scipy's kmeans2 with k-means++ seeding, fixed
seed) and store the result beside the dataset as `anchors-k<K>.npy`, its sha256 in `checksums.json`:
one file per vocabulary size, so heads that cluster different K (the cascade's 20, the scorer's 64)
on one dataset each keep theirs instead of recomputing over each other's.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2

from gfexp import checksums
from gfexp.data.dataset import SampleDataset
from gfexp.errors import UserError
from gfexp.io import write_atomic


def anchors_file(k: int) -> str:
    """The file name of a dataset's k-anchor vocabulary."""
    return f"anchors-k{k}.npy"


def kmeans_anchors(trajectories: np.ndarray, k: int = 20, *, seed: int = 0) -> np.ndarray:
    """Cluster trajectories [M, T, 2] into k centroids [k, T, 2], sorted by final x then y
    (a stable order, so anchor i means the same thing across runs)."""
    m, t, _ = trajectories.shape
    if k < 1 or m < k:
        raise UserError(f"need at least k trajectories to cluster, have {m}", key="anchors.k", value=k,
                        allowed=f"1..{m}")
    flat = trajectories.reshape(m, t * 2).astype(np.float64)
    centroids, _ = kmeans2(flat, k, minit="++", rng=np.random.default_rng(seed), iter=50)
    centroids = centroids.reshape(k, t, 2)
    order = np.lexsort((centroids[:, -1, 1], centroids[:, -1, 0]))
    return centroids[order].astype(np.float32)


def compute_anchors(dataset_dir: str | Path, k: int = 20, *, seed: int = 0,
                    out: str | Path | None = None) -> np.ndarray:
    """Compute the anchors of a train split folder and write them to `out` (default: the dataset's
    own `anchors-k<k>.npy`, the cache training reads); returns them."""
    ds = SampleDataset(dataset_dir)
    trajs = np.stack([ds[i][1].trajectory[:, :2].numpy() for i in range(len(ds))])
    anchors = kmeans_anchors(trajs, k, seed=seed)
    buf = io.BytesIO()
    np.save(buf, anchors, allow_pickle=False)
    path = Path(dataset_dir) / anchors_file(k) if out is None else Path(out)
    write_atomic(path, buf.getvalue())
    checksums.record(path)  # its sha256 beside it: a damaged file is computed again, not read
    return anchors


def load_anchors(dataset_dir: str | Path, k: int = 20) -> np.ndarray:
    """The stored anchors [k, 8, 2] of a train split, computed on first use, and again when the
    file does not match the sha256 recorded when it was written (or none was: older folders)."""
    path = Path(dataset_dir) / anchors_file(k)
    if path.exists() and path.name in checksums.recorded(path.parent) and checksums.problem(path) is None:
        anchors = np.load(path, allow_pickle=False)
        if len(anchors) == k:
            return anchors
    return compute_anchors(dataset_dir, k)

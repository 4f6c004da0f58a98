"""The interface every data source implements, and the one place that opens a split.

A data source is a `DATASET` registry entry (`data.source: <name>`). Whatever it reads, it writes
each split once into a dataset folder of gfexp's own layout (`gfexp.data.dataset`: manifest.json,
samples/<token>.npz, records/<token>.npz, anchors-k<K>.npy), content-addressed by everything the folder's
bytes depend on (its config block, its input files, the code that converts them), resumable, with
progress. Everything downstream -- training, evaluation, anchors, the scorer, viz -- reads that
folder through `SampleDataset`, so it sees the same contract (Features, Targets, SceneRecord) from
every source and never imports one.

    class MySource(DataSource):
        def ensure(self, cfg, split): ...   # build `split` if missing; return its folder

    DATASET.register("mine")(MySource)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import TYPE_CHECKING

from gfexp.errors import UserError

if TYPE_CHECKING:  # torch-free at import: `gfexp --help` loads the registry through this module
    import numpy as np

    from gfexp.data.records import SceneRecord

SPLITS = ("train", "val", "test")


class DataSource(ABC):
    """One kind of data. Methods take the experiment's `data:` block (`gfexp.data.config.DataConfig`).

    Subclasses implement `ensure`; `check`, `train_samples`, `repair`, `lidar_points` and
    `dataset_id` are optional refinements (docs/data.md, "Data sources").
    A folder's manifest names its source (`"source": NAME`), so a damaged file finds its repairer.
    """

    @abstractmethod
    def ensure(self, cfg, split: str) -> Path:
        """The folder of `split` (one of SPLITS), built on first use and reused after; resumes a
        partial build. Bad input is a UserError naming the file or key."""

    def open(self, cfg, split: str):
        """The split as a torch Dataset of (Features, Targets) with `.record(token)` and `.tokens`."""
        from gfexp.data.dataset import SampleDataset

        return SampleDataset(self.ensure(cfg, split))

    def records(self, cfg, split: str) -> "list[SceneRecord]":
        """Every scene record of the split, in token order (what the scorer needs)."""
        ds = self.open(cfg, split)
        return [ds.record(t) for t in ds.tokens]

    def anchors(self, cfg, k: int) -> "np.ndarray":
        """The K-means trajectory vocabulary [k, 8, 2] of the train split (`gfexp.data.anchors`)."""
        from gfexp.data.anchors import load_anchors

        return load_anchors(self.ensure(cfg, "train"), k)

    def check(self, cfg, *, file: str | None = None) -> None:
        """Validate the source's own keys of the data block before anything runs (no I/O heavier
        than stat). Default: nothing to check."""

    def train_samples(self, cfg) -> int | None:
        """Samples in the train split when known before building it (None: unknown)."""
        return None

    def lidar_points(self, dataset, token: str) -> "np.ndarray | None":
        """The 3-D LiDAR points [N, >=3] behind sample `token` of `dataset` (a SampleDataset this
        source wrote), in the ego frame, for `gfexp viz`; None when the source keeps none."""
        return None

    def dataset_id(self, cfg, split: str) -> str:
        """A short id of `split`'s content that needs no building (it names baseline result folders).
        Default: a hash of the data block's defining keys; a source with a content hash uses it."""
        import hashlib
        import json

        block = cfg.model_dump(mode="json", exclude={"root", "num_workers"})
        text = json.dumps({"split": split, "data": block}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def repair(self, folder: Path, manifest: dict, scene: int) -> None:
        """Write scene `scene` of a finished folder again, files as its manifest records them (called
        when a file's sha256 differs). Default: this source cannot, so the error says what to do."""
        raise UserError(f"a file of scene {scene} differs from the manifest's sha256 and source "
                        f"'{manifest.get('source')}' cannot write it again; build the dataset anew "
                        f"(delete {folder})", file=str(folder / "manifest.json"))


def source_of(cfg, *, file: str | None = None) -> DataSource:
    """The DataSource instance of a data block (`data.source`, a DATASET name)."""
    from gfexp.registry import DATASET

    entry = DATASET.get(cfg.source, key="data.source", file=file)
    return entry() if isinstance(entry, type) else entry


def manifest_source(folder: Path, manifest: dict) -> DataSource:
    """The source that wrote a dataset folder, as its manifest names it. A manifest from before
    folders named their source is the synthetic world's, the only source then."""
    from gfexp.registry import DATASET

    name = manifest.get("source", "synthetic")
    entry = DATASET.get(name, key="source", file=str(Path(folder) / "manifest.json"))
    return entry() if isinstance(entry, type) else entry


def repair(folder: Path, manifest: dict, scene: int) -> None:
    """Have the source that wrote `folder` write scene `scene` again (`DataSource.repair`)."""
    manifest_source(folder, manifest).repair(folder, manifest, scene)


def open_split(cfg, split: str):
    """The one way code opens data: `split` of the data block's source, built on first use."""
    return source_of(cfg).open(cfg, split)


def ensure_split(cfg, split: str) -> Path:
    """The folder of `split` of the data block's source, built on first use."""
    return source_of(cfg).ensure(cfg, split)

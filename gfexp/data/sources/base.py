"""The interface every data source implements, and the one place that opens a split.

A data source is a `DATASET` registry entry (`data.source: <name>`). Whatever it reads, it writes
each split once into a dataset folder of gfexp's own layout (`gfexp.data.dataset`: manifest.json,
samples/<token>.npz, records/<token>.npz, anchors.npy), content-addressed by everything the folder's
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

import numpy as np

if TYPE_CHECKING:  # records import torch (via the contract); `--help` of the data commands must not
    from gfexp.data.records import SceneRecord

SPLITS = ("train", "val", "test")


class DataSource(ABC):
    """One kind of data. Methods take the experiment's `data:` block (`gfexp.data.config.DataConfig`).

    Subclasses implement `ensure`; `check` and `train_samples` are optional refinements.
    """

    @abstractmethod
    def ensure(self, cfg, split: str) -> Path:
        """The folder of `split` (one of SPLITS), built on first use and reused after; resumes a
        partial build. Bad input is a UserError naming the file or key."""

    def open(self, cfg, split: str):
        """The split as a torch Dataset of (Features, Targets) with `.record(token)` and `.tokens`."""
        from gfexp.data.dataset import SampleDataset

        return SampleDataset(self.ensure(cfg, split))

    def records(self, cfg, split: str) -> list[SceneRecord]:
        """Every scene record of the split, in token order (what the scorer needs)."""
        ds = self.open(cfg, split)
        return [ds.record(t) for t in ds.tokens]

    def anchors(self, cfg, k: int) -> np.ndarray:
        """The K-means trajectory vocabulary [k, 8, 2] of the train split (`gfexp.data.anchors`)."""
        from gfexp.data.anchors import load_anchors

        return load_anchors(self.ensure(cfg, "train"), k)

    def check(self, cfg, *, file: str | None = None) -> None:
        """Validate the source's own keys of the data block before anything runs (no I/O heavier
        than stat). Default: nothing to check."""

    def train_samples(self, cfg) -> int | None:
        """Samples in the train split when known before building it (None: unknown)."""
        return None


def source_of(cfg, *, file: str | None = None) -> DataSource:
    """The DataSource instance of a data block (`data.source`, a DATASET name)."""
    from gfexp.registry import DATASET

    entry = DATASET.get(cfg.source, key="data.source", file=file)
    return entry() if isinstance(entry, type) else entry


def open_split(cfg, split: str):
    """The one way code opens data: `split` of the data block's source, built on first use."""
    return source_of(cfg).open(cfg, split)


def ensure_split(cfg, split: str) -> Path:
    """The folder of `split` of the data block's source, built on first use."""
    return source_of(cfg).ensure(cfg, split)

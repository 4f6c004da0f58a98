"""Data sources. `synthetic` (the built-in world) is the default; each source is a DATASET entry
with `ensure(cfg: DataConfig, split) -> Path` and `open(cfg, split) -> SampleDataset`."""

from __future__ import annotations

from gfexp.registry import DATASET


@DATASET.register("synthetic")
class SyntheticSource:
    """The procedural driving world, generated on first use and cached on disk."""

    @staticmethod
    def ensure(cfg, split: str):
        from gfexp.data.synthetic import ensure_dataset

        return ensure_dataset(cfg, split)

    @staticmethod
    def open(cfg, split: str):
        from gfexp.data.synthetic import open_split

        return open_split(cfg, split)

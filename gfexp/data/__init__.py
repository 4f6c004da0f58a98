"""The data layer: the sample contract (`contract.py`), scene records (`records.py`), dataset folders
(`dataset.py`), anchors, the scene filter, and the sources that fill the folders (`sources/`: the
built-in world `synthetic`, NAVSIM, plugins), each a DATASET entry behind `DataSource`.

Code opens data only through `open_split(cfg, split)` (or `ensure_split` for the folder), never a
source module, so training, evaluation, anchors and viz run unchanged on every source.
"""

from __future__ import annotations

from gfexp.data.sources.base import SPLITS, DataSource, ensure_split, open_split, source_of

__all__ = ["SPLITS", "DataSource", "ensure_split", "open_split", "source_of"]

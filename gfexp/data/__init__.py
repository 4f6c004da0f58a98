"""The data layer: the sample contract (`contract.py`), scene records (`records.py`), dataset folders
(`dataset.py`), anchors, the scene filter, and the sources that fill the folders (`sources/`: the
built-in world `synthetic`, NAVSIM, plugins), each a DATASET entry behind `DataSource`.

Code opens data only through `open_split(cfg, split)` (or `ensure_split` for the folder), never a
source module, so training, evaluation, anchors and viz run unchanged on every source.
"""

from __future__ import annotations

__all__ = ["SPLITS", "DataSource", "ensure_split", "open_split", "source_of"]


def __getattr__(name: str):
    # Lazy (PEP 562): `gfexp.data.config` is read by every command's --help, which must not pay for
    # torch (the records and the contract import it); the sources load on first use.
    if name in __all__:
        from gfexp.data.sources import base

        return getattr(base, name)
    raise AttributeError(f"module 'gfexp.data' has no attribute {name!r}")

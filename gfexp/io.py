"""Atomic, deterministic file writes: one place for the run store, the dataset cache and the records.

Writes go to a temporary file in the same folder, then `os.replace` it into place, so a reader (or a
run killed half-way) never sees a half-written file. `.npz` archives are written with fixed zip
timestamps, so the same arrays always give the same bytes (numpy's own savez stamps the clock).
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Replace `path` with `data` in one rename (readers see the old or the new file, never half)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)


def write_json(path: str | Path, data: Any) -> None:
    """Atomically write `data` as JSON; NaN and infinity are refused (they are not JSON)."""
    write_atomic(path, json.dumps(data, indent=1, allow_nan=False) + "\n")


def read_json(path: str | Path) -> Any | None:
    """The JSON in `path`, or None when it is missing or unreadable (a run killed mid-write)."""
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def npz_bytes(arrays: Mapping[str, np.ndarray], *, compress: bool = True) -> bytes:
    """The bytes of an .npz archive of `arrays`, identical for identical arrays."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=method) as zf:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = method
            zf.writestr(info, member.getvalue(), compresslevel=1 if compress else None)
    return buf.getvalue()


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], *, compress: bool = True) -> None:
    write_atomic(path, npz_bytes(arrays, compress=compress))

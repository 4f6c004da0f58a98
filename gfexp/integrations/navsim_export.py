"""Per-token predictions and NAVSIM submission pickles, written without importing navsim.

Predictions file (`gfexp navsim predict`): JSON, `{"format": "gfexp-navsim-predictions/1",
"navsim_split": ..., "sampling": {"num_poses": 8, "time_horizon": 4.0, "interval_length": 0.5},
"first_stage": {token: [[x, y, heading] x 8]}, "second_stage": {token: ...}}`, poses in the
current ego (rear-axle) frame, as NAVSIM's `Trajectory.poses`.

Submission pickle (`gfexp navsim export`), the layout of the NAVSIM version it targets:
- `v2` (navsim `planning/script/run_create_submission_pickle.py` at 0a380a9, navhard / the 2025
  challenge): {"team_name", "authors", "email", "institution", "country / region",
  "first_stage_predictions": [{token: Trajectory}], "second_stage_predictions": [{token: Trajectory}]};
- `v1.1` (the v1.1 branch, navtest leaderboard): the same metadata and "predictions": [{token: Trajectory}]
  (not checked against that branch's file, taken from its documentation: docs/navsim.md).
`Trajectory` is `navsim.common.dataclasses.Trajectory(poses float32 [8, 3], trajectory_sampling)`
with nuplan's `TrajectorySampling(num_poses=8, time_horizon=4, interval_length=0.5)`; both are plain
dataclasses, pickled by class name and `__dict__`. gfexp pickles stand-ins registered under those
names for the dump, so NAVSIM's environment unpickles real Trajectory objects.
"""

from __future__ import annotations

import contextlib
import json
import pickle
import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gfexp.errors import UserError

FORMAT = "gfexp-navsim-predictions/1"
SAMPLING = {"num_poses": 8, "time_horizon": 4.0, "interval_length": 0.5}
TRAJECTORY_MODULE = "navsim.common.dataclasses"
SAMPLING_MODULE = "nuplan.planning.simulation.trajectory.trajectory_sampling"
VERSIONS = ("v1.1", "v2")
METADATA = ("team_name", "authors", "email", "institution", "country / region")


def write_predictions(path: str | Path, first: dict, second: dict | None = None, *, navsim_split: str = "navtest",
                      meta: dict | None = None) -> Path:
    from gfexp.io import write_json

    def rows(d):
        out = {}
        for token, poses in d.items():
            p = np.asarray(poses, dtype=np.float64)
            if p.shape != (8, 3) or not np.isfinite(p).all():
                raise UserError("a prediction must be 8 finite poses (x, y, heading)", key=str(token), value=p.shape)
            out[str(token)] = p.tolist()
        return out

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, {"format": FORMAT, "navsim_split": navsim_split, "sampling": SAMPLING,
                      "first_stage": rows(first), "second_stage": rows(second or {}), "meta": meta or {}})
    return path


def read_predictions(path: str | Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"not a predictions file ({exc})", file=str(path)) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UserError("not a gfexp predictions file", file=str(path), key="format",
                        value=data.get("format") if isinstance(data, dict) else None, allowed=[FORMAT])
    return data


@dataclass
class _TrajectorySampling:  # nuplan's TrajectorySampling, its fields after __post_init__
    num_poses: int | None = None
    time_horizon: float | None = None
    interval_length: float | None = None


@dataclass
class _Trajectory:  # navsim.common.dataclasses.Trajectory
    poses: np.ndarray
    trajectory_sampling: _TrajectorySampling


@contextlib.contextmanager
def _classes():
    """(Trajectory, TrajectorySampling): navsim's own where they are already imported (inside
    NAVSIM's environment), else stand-ins registered under their module names for the dump."""
    if TRAJECTORY_MODULE in sys.modules and SAMPLING_MODULE in sys.modules:
        yield sys.modules[TRAJECTORY_MODULE].Trajectory, sys.modules[SAMPLING_MODULE].TrajectorySampling
        return
    added: list[str] = []
    for name, cls, attr in ((TRAJECTORY_MODULE, _Trajectory, "Trajectory"),
                            (SAMPLING_MODULE, _TrajectorySampling, "TrajectorySampling")):
        if name in sys.modules:
            raise UserError(f"{name} is imported but incomplete; export from a fresh interpreter")
        parts = name.split(".")
        for k in range(1, len(parts) + 1):  # pickle imports the parent packages too
            prefix = ".".join(parts[:k])
            if prefix not in sys.modules:
                sys.modules[prefix] = types.ModuleType(prefix)
                added.append(prefix)
        setattr(sys.modules[name], attr, cls)
        cls.__module__, cls.__qualname__, cls.__name__ = name, attr, attr
    try:
        yield _Trajectory, _TrajectorySampling
    finally:
        for prefix in added:
            sys.modules.pop(prefix, None)
        for cls, attr in ((_Trajectory, "Trajectory"), (_TrajectorySampling, "TrajectorySampling")):
            cls.__module__, cls.__qualname__ = __name__, f"_{attr}"


def submission(preds: dict, *, version: str, metadata: dict, second: dict | None = None) -> bytes:
    """The pickle bytes of a submission for `version` (VERSIONS) from a predictions dict."""
    if version not in VERSIONS:
        raise UserError("unknown NAVSIM submission version", key="--version", value=version, allowed=VERSIONS)
    missing = [k for k in METADATA if not metadata.get(k)]
    if missing:
        raise UserError("the submission needs its metadata", key=missing[0], allowed=METADATA)
    with _classes() as (Trajectory, TrajectorySampling):
        def trajs(d):
            out = {}
            for token, poses in d.items():
                sampling = TrajectorySampling(**SAMPLING) if TrajectorySampling is _TrajectorySampling else \
                    TrajectorySampling(time_horizon=SAMPLING["time_horizon"], interval_length=SAMPLING["interval_length"])
                out[token] = Trajectory(np.asarray(poses, dtype=np.float32), sampling)
            return out

        body = {k: metadata[k] for k in METADATA}
        if version == "v1.1":
            body["predictions"] = [trajs(preds["first_stage"])]
        else:
            body["first_stage_predictions"] = [trajs(preds["first_stage"])]
            body["second_stage_predictions"] = [trajs(second if second is not None else preds["second_stage"])]
        return pickle.dumps(body)


def write_submission(path: str | Path, preds: dict, **kwargs) -> Path:
    from gfexp.io import write_atomic

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, submission(preds, **kwargs))
    return path

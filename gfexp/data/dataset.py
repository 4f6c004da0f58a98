"""Reading a generated dataset: a torch `Dataset` of (Features, Targets) plus scene records.

On-disk layout of one dataset folder (written by a data source, `gfexp.data.sources`):

    <root>/<preset>-<split>-<hash>/
        manifest.json         source name, its config, token list, `complete` flag
        samples/<token>.npz   the tensors of one sample (compact dtypes, see `encode_sample`)
        records/<token>.npz   its SceneRecord (map, agents over time, lights, expert log, route)
        anchors.npy           K-means trajectory vocabulary [K, 8, 2] (train splits, `gfexp data anchors`)

Every file a manifest lists (`files`: sha256 and size) is checked as it is read; one that differs is
written again with its scene by the source that wrote it (`DataSource.repair`), and one that still differs is
a UserError naming it. A folder from before manifests recorded hashes is read unchecked, except
that its tokens must not repeat and an unreadable file is an error naming it.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from gfexp.data.contract import LIDAR_HIST_MAX, Features, Preset, Targets
from gfexp.data.records import SceneRecord
from gfexp.errors import UserError

MANIFEST = "manifest.json"


def encode_sample(feats: Features, targs: Targets) -> dict[str, np.ndarray]:
    """Arrays to store for one sample. Camera as uint8 and LiDAR as point counts keep files small;
    decoding gives the contract's float tensors back (camera to within 1/255, LiDAR exactly)."""
    return {
        "camera": np.round(feats.camera.numpy() * 255).astype(np.uint8),
        "lidar2img": feats.lidar2img.numpy().astype(np.float32),
        "lidar_counts": np.round(feats.lidar_bev.numpy() * LIDAR_HIST_MAX).astype(np.uint8),
        "status": feats.status.numpy().astype(np.float32),
        "trajectory": targs.trajectory.numpy().astype(np.float32),
        "bev_semantic": targs.bev_semantic.numpy().astype(np.uint8),
        "agents": targs.agents.numpy().astype(np.float32),
        "agents_mask": targs.agents_mask.numpy().astype(bool),
    }


def decode_sample(z, token: str) -> tuple[Features, Targets]:
    feats = Features(
        camera=torch.from_numpy(z["camera"].astype(np.float32) / 255.0),
        lidar2img=torch.from_numpy(z["lidar2img"]),
        lidar_bev=torch.from_numpy(z["lidar_counts"].astype(np.float32) / LIDAR_HIST_MAX),
        status=torch.from_numpy(z["status"]),
        token=token,
    )
    targs = Targets(
        trajectory=torch.from_numpy(z["trajectory"]),
        bev_semantic=torch.from_numpy(z["bev_semantic"].astype(np.int64)),
        agents=torch.from_numpy(z["agents"]),
        agents_mask=torch.from_numpy(z["agents_mask"]),
        token=token,
    )
    return feats, targs


def manifest_digest(manifest: dict) -> str:
    """sha256 of a manifest's canonical JSON without its `digest` (what the digest must equal)."""
    body = {k: v for k, v in manifest.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def manifest_problem(manifest) -> str | None:
    """Why a manifest cannot be trusted (None when its digest, tokens and files agree)."""
    if not isinstance(manifest, dict) or not manifest.get("complete"):
        return "missing, not JSON or not complete"
    if manifest.get("digest") != manifest_digest(manifest):
        return "its content does not match its digest (edited or damaged)"
    tokens = manifest.get("tokens")
    if not isinstance(tokens, list) or len(set(map(str, tokens))) != len(tokens):
        return "its token list repeats a token"
    files, scenes = manifest.get("files") or {}, manifest.get("token_scene") or {}
    missing = [t for t in tokens if t not in scenes or f"samples/{t}.npz" not in files]
    return f"token {missing[0]!r} has no recorded files" if missing else None


def read_manifest(path: Path) -> dict:
    file = Path(path) / MANIFEST
    if not file.exists():
        raise UserError("not a gfexp dataset folder (no manifest.json)", file=str(path))
    try:
        manifest = json.loads(file.read_bytes())
    except ValueError:
        manifest = None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("tokens", []), list) or (
            "digest" in manifest and manifest["digest"] != manifest_digest(manifest)):
        raise UserError("damaged manifest (not JSON, or edited: its digest does not match); rerun `gfexp data "
                        "generate` with the same config to rebuild it", file=str(file))
    return manifest


class SampleDataset(Dataset):
    """A generated split. `ds[i] -> (Features, Targets)`; `ds.record(token) -> SceneRecord`."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        manifest = read_manifest(self.path)
        if not manifest.get("complete"):
            raise UserError("dataset folder is incomplete; rerun `gfexp data generate` to finish it",
                            file=str(self.path))
        self.manifest = manifest
        self.tokens: list[str] = list(manifest["tokens"])
        if len(set(self.tokens)) != len(self.tokens):
            raise UserError("damaged manifest: its token list repeats a token; rerun `gfexp data "
                            "generate` with the same config to rebuild it", file=str(self.path / MANIFEST))
        self._files: dict = manifest.get("files") or {}  # rel path -> [sha256, size]; {}: unchecked
        self.preset = Preset.get(manifest["config"]["preset"])
        self._index = {t: i for i, t in enumerate(self.tokens)}
        self._records: dict[str, SceneRecord] = {}  # small cache; the scorer asks per token

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, i: int) -> tuple[Features, Targets]:
        token = self.tokens[i]
        with np.load(self.read(f"samples/{token}.npz"), allow_pickle=False) as z:
            return decode_sample(z, token)

    def read(self, rel: str) -> io.BytesIO:
        """The bytes of a file of this dataset, checked against the manifest's sha256; a file that
        differs is generated again (its scene) first. Unreadable: a UserError naming it."""
        data = self._bytes(rel)
        expected = self._files.get(rel)
        if expected is not None and hashlib.sha256(data).hexdigest() != expected[0]:
            from gfexp.data.sources.base import repair  # the source named in the manifest rewrites it

            repair(self.path, self.manifest, self.manifest["token_scene"][Path(rel).stem])
            data = self._bytes(rel)
        if not zipfile.is_zipfile(io.BytesIO(data)):
            raise UserError("damaged dataset file (not an .npz archive); delete the dataset folder to "
                            "generate it anew", file=str(self.path / rel))
        return io.BytesIO(data)

    def _bytes(self, rel: str) -> bytes:
        try:
            return (self.path / rel).read_bytes()
        except FileNotFoundError:
            if rel in self._files:
                return b""  # recorded, so generated again by `read`
            raise UserError("dataset file missing", file=str(self.path / rel)) from None

    def index_of(self, token: str) -> int:
        if token not in self._index:
            raise UserError("token not in this dataset", file=str(self.path), key="token", value=token)
        return self._index[token]

    def record(self, token: str) -> SceneRecord:
        if token not in self._records:
            self.index_of(token)
            if len(self._records) >= 256:
                self._records.pop(next(iter(self._records)))
            self._records[token] = SceneRecord.load(self.read(f"records/{token}.npz"))
        return self._records[token]

    def anchors(self) -> np.ndarray:
        """The K-means anchor vocabulary stored with this (train) split."""
        from gfexp.data.anchors import load_anchors

        return load_anchors(self.path)

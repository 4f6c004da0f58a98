"""`NavsimSource`: NAVSIM scenes converted into gfexp dataset folders (`data.source: navsim`).

    data:
      source: navsim
      preset: paper
      navsim:
        logs: /data/navsim/navsim_logs          # <logs>/<data_split>/<log>.pkl
        sensor_blobs: /data/navsim/sensor_blobs # <sensor_blobs>/<data_split>/<log>/CAM_*/..., MergedPointCloud/...
        maps: /data/navsim/maps                 # nuplan-maps-v1.0.json, <location>/<version>/map.gpkg
        splits:
          train: {data_split: trainval, scene_filter: .../scene_filter/navtrain.yaml}
          test: {data_split: test, scene_filter: .../scene_filter/navtest.yaml}
        trusted_cache: null                     # NAVSIM's TransFuser cache; read only if set
        max_missing_fraction: 0.01

A split's folder is `<data.root>/navsim-<preset>-<split>-<hash>`, the hash over the data block
(preset and `navsim:`), the inputs' identities and the converting code's source. Inputs are
identified by path, size and mtime (stat only: hashing hundreds of GB of logs and blobs on every
start is not affordable), the scene-filter YAML by its sha256 (it is small and edited by hand, and
copies keep mtimes). Sensor blobs are not in the hash (millions of files): their size and mtime
are recorded per token in the scene markers. Conversion runs one log per job, in parallel, with
progress, and resumes at the first log without a marker. A scene whose JPEG or PCD is missing is
skipped and listed in the manifest's `missing`; more than `max_missing_fraction` of the scenes
missing is a UserError naming the first files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import sys
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from gfexp.configbase import Strict
from gfexp.data.sources.base import DataSource
from gfexp.errors import UserError
from gfexp.registry import DATASET

EXPECTED_TREE = """\
expected folders (NAVSIM's download scripts, download/download_*.sh in its repository, lay them out so):
  <logs>/<data_split>/<log>.pkl                       OpenScene log pickles (navsim_logs/)
  <sensor_blobs>/<data_split>/<log>/CAM_L0|CAM_F0|CAM_R0/<token>.jpg
  <sensor_blobs>/<data_split>/<log>/MergedPointCloud/<token>.pcd
  <maps>/nuplan-maps-v1.0.json                        nuPlan maps v1.0
  <maps>/<location>/<version>/map.gpkg
  <scene_filter>.yaml                                 navsim/planning/script/config/common/train_test_split/scene_filter/
  [<trusted_cache>/<log>/<token>/transfuser_feature.gz, transfuser_target.gz]"""
PIP = "pip install 'gfexp[navsim]'"


class NavsimSplit(Strict):
    data_split: str = Field(min_length=1)  # folder under logs/ and sensor_blobs/: trainval, test, mini, ...
    scene_filter: str = Field(min_length=1)  # a NAVSIM SceneFilter YAML (navtest.yaml, navtrain.yaml, ...)


class NavsimConfig(Strict):
    """The `data.navsim` block."""

    logs: str
    sensor_blobs: str
    maps: str
    splits: dict[Literal["train", "val", "test"], NavsimSplit]
    trusted_cache: str | None = None  # NAVSIM's TransFuser cache (torch pickles): read only when set
    camera: Literal["centre_crop_bilinear"] = "centre_crop_bilinear"  # 1920 x 1080 -> preset (docs/navsim.md)
    max_missing_fraction: float = Field(0.01, ge=0.0, le=1.0)
    map_radius_m: float = Field(120.0, gt=0.0)  # map kept around the current ego (records stay small)
    jobs: int | None = Field(None, ge=1)  # conversion processes (default: all cores); not in the hash


_CODE = ("data/sources/navsim/*.py", "data/contract.py", "data/records.py", "data/dataset.py", "io.py",
         "data/targets.py", "data/raster.py")


def require_extra() -> None:
    missing = []
    for mod in ("PIL", "pyogrio", "pyproj"):
        try:
            __import__(mod)
        except ImportError:
            missing.append(mod)
    if missing:
        raise UserError(f"the navsim source needs the navsim extra ({', '.join(missing)} missing): {PIP}")


def navsim_config(cfg, *, file: str | None = None) -> NavsimConfig:
    from gfexp.configbase import parse_block

    block = getattr(cfg, "navsim", None) or {}
    if not block:
        raise UserError("data.source navsim needs a data.navsim block (logs, sensor_blobs, maps, splits)",
                        file=file, key="data.navsim", details=EXPECTED_TREE)
    return parse_block(NavsimConfig, block, key="data.navsim", file=file)


def check_roots(nc: NavsimConfig, split: str | None = None, *, file: str | None = None) -> None:
    """Every root the config names exists (stat only); else a UserError with the expected tree."""
    named = [("logs", nc.logs), ("sensor_blobs", nc.sensor_blobs), ("maps", nc.maps)]
    for name, s in nc.splits.items():
        if split is None or name == split:
            named += [(f"splits.{name}.scene_filter", s.scene_filter),
                      (f"splits.{name}.data_split", str(Path(nc.logs) / s.data_split))]
    if nc.trusted_cache:
        named.append(("trusted_cache", nc.trusted_cache))
    for key, path in named:
        if not Path(path).exists():
            raise UserError("not found", file=file, key=f"data.navsim.{key}", value=path, details=EXPECTED_TREE)


@DATASET.register("navsim")
class NavsimSource(DataSource):
    """NAVSIM / OpenScene logs, sensor blobs and nuPlan maps, converted once per split."""

    def check(self, cfg, *, file: str | None = None) -> None:
        nc = navsim_config(cfg, file=file)
        require_extra()
        check_roots(nc, file=file)
        if nc.trusted_cache and cfg.preset != "paper":
            raise UserError("NAVSIM's TransFuser cache has the paper preset's shapes", file=file,
                            key="data.preset", value=cfg.preset, allowed=["paper"])

    def ensure(self, cfg, split: str) -> Path:
        nc = navsim_config(cfg)
        if split not in nc.splits:
            raise UserError("no NAVSIM split configured for this gfexp split", key=f"data.navsim.splits.{split}",
                            allowed=sorted(nc.splits))
        self.check(cfg)
        return convert(nc, cfg.preset, split, cfg.root)

    def repair(self, folder: Path, manifest: dict, scene: int) -> None:
        """Convert the token of `scene` again (each NAVSIM token is its own scene in the manifest)."""
        token = next((t for t, i in manifest["token_scene"].items() if i == scene), None)
        if token is None:
            raise UserError(f"the manifest has no token for scene {scene}", file=str(Path(folder) / "manifest.json"))
        repair_token(folder, manifest, token)


# ---- conversion ----------------------------------------------------------------------------------


def _stat(path: Path) -> list:
    st = path.stat()
    return [str(path), st.st_size, st.st_mtime_ns]


def _code_fingerprint() -> str:
    package = Path(__file__).resolve().parents[3]
    h = hashlib.sha256()
    for pattern in _CODE:
        for f in sorted(package.glob(pattern)):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def log_files(nc: NavsimConfig, split: str, spec) -> list[Path]:
    folder = Path(nc.logs) / nc.splits[split].data_split
    files = sorted(folder.glob("*.pkl"))
    if spec.log_names is not None:
        wanted = set(spec.log_names)
        files = [f for f in files if f.stem in wanted]
    return files


def identity(nc: NavsimConfig, preset: str, split: str) -> dict:
    from gfexp.data.sources.navsim.formats import load_scene_filter

    spec_path = Path(nc.splits[split].scene_filter)
    spec = load_scene_filter(spec_path)
    maps = Path(nc.maps)
    return {
        "source": "navsim", "preset": preset, "split": split,
        "navsim": nc.model_dump(exclude={"jobs"}),
        "scene_filter_sha256": hashlib.sha256(spec_path.read_bytes()).hexdigest(),
        "logs": [_stat(f) for f in log_files(nc, split, spec)],
        "maps": [_stat(f) for f in sorted([maps / "nuplan-maps-v1.0.json", *maps.glob("*/*/map.gpkg")]) if f.exists()],
        "code": _code_fingerprint(),
    }


def dataset_folder(nc: NavsimConfig, preset: str, split: str, root: str | Path) -> tuple[Path, dict]:
    ident = identity(nc, preset, split)
    digest = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:12]
    return Path(root) / f"navsim-{preset}-{split}-{digest}", ident


def convert(nc: NavsimConfig, preset: str, split: str, root: str | Path, *, quiet: bool = False) -> Path:
    """Build (or reuse, or finish) the dataset folder of one split; returns it."""
    import io

    from gfexp.data.dataset import MANIFEST, manifest_digest, manifest_problem
    from gfexp.data.sources.navsim.formats import load_scene_filter
    from gfexp.io import read_json, stale_temps, write_json
    from gfexp.progress import progress

    folder, ident = dataset_folder(nc, preset, split, root)
    manifest = read_json(folder / MANIFEST)
    if manifest_problem(manifest) is None:
        for rel, (_, size) in sorted(manifest["files"].items()):  # stat only; sha256 is checked on read
            path = folder / rel
            if not path.is_file() or path.stat().st_size != size:
                _warn(f"{path}: missing or truncated; converting its scene again")
                repair_token(folder, manifest, Path(rel).stem)
        return folder
    for sub in ("samples", "records", "scenes"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
        for stale in stale_temps(folder / sub):
            stale.unlink(missing_ok=True)
    spec = load_scene_filter(nc.splits[split].scene_filter)
    logs = log_files(nc, split, spec)
    if not logs:
        raise UserError(f"no log pickles of the scene filter under {Path(nc.logs) / nc.splits[split].data_split}",
                        key=f"data.navsim.splits.{split}.data_split", details=EXPECTED_TREE)
    job_cfg = json.dumps({"navsim": nc.model_dump(), "preset": preset, "split": split})
    todo = [i for i, f in enumerate(logs) if _read_marker(folder, f.stem) is None]
    bar = progress(total=len(logs), desc=f"navsim {folder.name}", stream=io.StringIO() if quiet else None)
    bar.update(len(logs) - len(todo))
    work = [(str(logs[i]), str(folder), job_cfg) for i in todo]
    jobs = min(nc.jobs or os.cpu_count() or 1, max(len(work), 1))
    if jobs > 1:
        with mp.get_context("fork").Pool(jobs) as pool:
            for _ in pool.imap_unordered(convert_log, work):
                bar.update(1)
    else:
        for job in work:
            convert_log(job)
            bar.update(1)
    bar.close()
    tokens, files, missing, stats = [], {}, {}, {}
    for f in logs:
        marker = _read_marker(folder, f.stem)
        tokens += marker["tokens"]
        files.update(marker["files"])
        missing.update(marker["missing"])
        stats.update(marker["sensors"])
    if spec.max_scenes is not None:
        tokens = tokens[:spec.max_scenes]
    total = len(tokens) + len(missing)
    if not tokens or (total and len(missing) / total > nc.max_missing_fraction):
        first = [p for paths in list(missing.values())[:5] for p in paths][:5]
        raise UserError(f"{len(missing)} of {total} scenes lack sensor files (more than "
                        f"max_missing_fraction {nc.max_missing_fraction}); first missing: {first}",
                        key="data.navsim.max_missing_fraction", value=nc.max_missing_fraction)
    keep = {f"{sub}/{t}.npz" for t in tokens for sub in ("samples", "records")}
    manifest = {"source": "navsim", "config": {"preset": preset, "split": split, "navsim": nc.model_dump()},
                "identity": ident, "code": ident["code"], "tokens": tokens,
                "files": {k: v for k, v in files.items() if k in keep},
                "token_scene": {t: i for i, t in enumerate(tokens)}, "missing": missing,
                "sensors": {t: stats[t] for t in tokens if t in stats}, "complete": True}
    write_json(folder / MANIFEST, {**manifest, "digest": manifest_digest(manifest)})
    return folder


def _marker_path(folder: Path, log: str) -> Path:
    return Path(folder) / "scenes" / f"{log}.json"


def _read_marker(folder: Path, log: str) -> dict | None:
    from gfexp.io import read_json

    m = read_json(_marker_path(folder, log))
    ok = isinstance(m, dict) and all(k in m for k in ("tokens", "files", "missing", "sensors"))
    return m if ok else None


def convert_log(job: tuple, only: set[str] | None = None) -> list[str]:
    """Worker: convert every scene of one log (or those in `only`); writes the log's marker."""
    import torch

    from gfexp.data.contract import Preset
    from gfexp.data.dataset import encode_sample
    from gfexp.data.sources.navsim import features as F
    from gfexp.data.sources.navsim.formats import (FEATURE_BUILDER, TARGET_BUILDER, VIEW_CHANNEL, cache_path,
                                                   load_cache_file, load_log, load_scene_filter, read_jpeg, read_pcd,
                                                   split_scenes)
    from gfexp.data.sources.navsim.maps import load_map
    from gfexp.data.sources.navsim.scenes import build_record, scene_origin
    from gfexp.io import file_sha256, npz_bytes, write_atomic, write_json

    torch.set_num_threads(1)
    log_path, folder, cfg_json = job
    folder = Path(folder)
    cfg = json.loads(cfg_json)
    nc = NavsimConfig.model_validate(cfg["navsim"])
    preset = Preset.get(cfg["preset"])
    spec = load_scene_filter(nc.splits[cfg["split"]].scene_filter)
    blobs = Path(nc.sensor_blobs) / nc.splits[cfg["split"]].data_split
    frames = load_log(log_path)
    scenes = split_scenes(frames, spec)
    if not scenes:
        if only is None:
            write_json(_marker_path(folder, Path(log_path).stem), {"tokens": [], "files": {}, "missing": {}, "sensors": {}})
        return []
    nmap = load_map(nc.maps, str(frames[0]["map_location"]))
    origin = scene_origin(frames[0])  # one per log: the log's records share a frame
    index = {str(f["token"]): i for i, f in enumerate(frames)}
    scene_tokens = {t for _, t in scenes}
    tokens, files, missing, sensors = [], {}, {}, {}
    for start, token in scenes:
        if only is not None and token not in only:
            continue
        window = frames[start:start + spec.num_frames]
        current = window[spec.num_history_frames - 1]
        cur = index[token]
        prev = str(frames[cur - 1]["token"]) if cur > 0 and str(frames[cur - 1]["token"]) in scene_tokens else None
        paths = {v: blobs / current["cams"][VIEW_CHANNEL[v]]["data_path"] for v in VIEW_CHANNEL}
        paths["lidar"] = blobs / str(current["lidar_path"])
        lacking = [str(p) for p in paths.values() if not p.is_file()]
        if lacking:
            missing[token] = lacking
            continue
        center = np.asarray(current["ego2global_translation"], dtype=np.float64)[:2]
        record = build_record(window, crop_map(nmap, center, nc.map_radius_m, origin),
                              num_history=spec.num_history_frames, prev_token=prev)
        images = {v: read_jpeg(paths[v]) for v in VIEW_CHANNEL}
        points = read_pcd(paths["lidar"].read_bytes(), source=str(paths["lidar"]))
        feats = F.features(current, images, points, preset)
        targs = F.targets(record, preset)
        if nc.trusted_cache:
            fp = cache_path(nc.trusted_cache, str(current["log_name"]), token, FEATURE_BUILDER)
            tp = cache_path(nc.trusted_cache, str(current["log_name"]), token, TARGET_BUILDER)
            if not (fp.is_file() and tp.is_file()):
                missing[token] = [str(p) for p in (fp, tp) if not p.is_file()]
                continue
            feats, targs = F.cache_features(load_cache_file(fp, trusted=True), load_cache_file(tp, trusted=True),
                                            token, feats.camera, feats.lidar2img)
        feats.validate(preset)
        targs.validate(preset)
        data = npz_bytes(encode_sample(feats, targs))
        write_atomic(folder / "samples" / f"{token}.npz", data)
        files[f"samples/{token}.npz"] = [hashlib.sha256(data).hexdigest(), len(data)]
        rec_path = folder / "records" / f"{token}.npz"
        record.save(rec_path)
        files[f"records/{token}.npz"] = [file_sha256(rec_path), rec_path.stat().st_size]
        sensors[token] = {k: [p.stat().st_size, p.stat().st_mtime_ns] for k, p in paths.items()}
        tokens.append(token)
    if only is None:
        write_json(_marker_path(folder, Path(log_path).stem),
                   {"tokens": tokens, "files": files, "missing": missing, "sensors": sensors})
    return tokens


def crop_map(nmap, center: np.ndarray, radius: float, origin=(0.0, 0.0)):
    """The map within `radius` (a square) of `center`: lanes whose centreline crosses the square,
    links to dropped lanes removed, polygons clipped, lights kept with the lanes they govern; then
    moved by -origin (the record's frame)."""
    import shapely

    from gfexp.data.records import MapRecord

    m = nmap.record
    x0, y0 = center - radius
    x1, y1 = center + radius
    ids = list(m.lanes)
    lines = [shapely.LineString(m.lanes[i].centerline) for i in ids]
    hit = shapely.intersects(lines, shapely.box(x0, y0, x1, y1)) if ids else []
    keep = {lid for lid, ok in zip(ids, hit) if ok}
    shift = np.asarray(origin, dtype=np.float64)
    lanes = {}
    for lid in sorted(keep):
        ln = m.lanes[lid]
        lanes[lid] = dataclasses.replace(
            ln, centerline=ln.centerline - shift, successors=tuple(s for s in ln.successors if s in keep),
            predecessors=tuple(p for p in ln.predecessors if p in keep),
            left=ln.left if ln.left in keep else None, right=ln.right if ln.right in keep else None)

    def moved(g):
        return shapely.transform(g, lambda xy: xy - shift)

    def clip(geoms):
        out = [shapely.clip_by_rect(g, x0, y0, x1, y1) for g in geoms]
        return [moved(g) for g in out if not g.is_empty]

    lights = [dataclasses.replace(lt, stop_line=lt.stop_line - shift,
                                  lane_ids=tuple(i for i in lt.lane_ids if i in keep)) for lt in m.lights]
    lights = [lt for lt in lights if lt.lane_ids]
    record = MapRecord(lanes=lanes, drivable=moved(shapely.clip_by_rect(m.drivable, x0, y0, x1, y1)),
                       walkways=clip(m.walkways), crosswalks=clip(m.crosswalks),
                       intersections=clip(m.intersections), lights=lights)
    return dataclasses.replace(nmap, record=record, roadblock={k: v for k, v in nmap.roadblock.items() if k in keep},
                               origin=tuple(float(v) for v in shift))


def repair_token(folder: Path, manifest: dict, token: str) -> None:
    """Convert one token of a finished folder again (a file differs from its recorded sha256)."""
    cfg = manifest["config"]
    nc = NavsimConfig.model_validate(cfg["navsim"])
    log = next((f for f in log_files(nc, cfg["split"], _spec(nc, cfg["split"]))
                if token in _log_tokens(f)), None)
    if log is None:
        raise UserError("cannot convert the token again: its log is gone", file=str(folder), key="token", value=token)
    convert_log((str(log), str(folder), json.dumps({"navsim": cfg["navsim"], "preset": cfg["preset"],
                                                    "split": cfg["split"]})), only={token})
    from gfexp.io import file_sha256

    for sub in ("samples", "records"):
        rel = f"{sub}/{token}.npz"
        if file_sha256(folder / rel) != manifest["files"][rel][0]:
            raise UserError(f"converted again, but the file differs from the manifest's sha256 (other library "
                            f"versions, or changed NAVSIM files?); delete {folder} to convert anew", file=str(folder / rel))


def _spec(nc, split):
    from gfexp.data.sources.navsim.formats import load_scene_filter

    return load_scene_filter(nc.splits[split].scene_filter)


def _log_tokens(path: Path) -> set[str]:
    from gfexp.data.sources.navsim.formats import load_log

    return {str(f["token"]) for f in load_log(path)}


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr, flush=True)

"""The `synthetic` data source: the procedural world's datasets, content-addressed, resumable, parallel.

This is the one module of the data layer that imports the world (`gfexp.world`); everything else
reads its folders through `gfexp.data.dataset.SampleDataset` (tests/test_layers.py keeps it so).

A dataset is fully determined by its `GeneratorConfig` plus the code that generates it, so the
folder name is a hash of both: the same config reuses the same folder (never regenerated), a changed
world or sensor code gets a new one. Generation is per scene (one seeded episode -> `samples_per_scene`
tokens 0.5 s apart); each finished scene leaves a marker, so a killed run resumes where it stopped.

With a scene filter (`GeneratorConfig.filter`, `gfexp.data.filter`), scene seeds are candidates:
candidate i has the seed and kind that scene i of the unfiltered dataset has; each is simulated,
its trivial-planner score decides whether it is kept (rendered and written) or dropped (a marker
only, so a resumed run does not redo it), and the split is the first `scenes` kept candidates in
index order, whatever the worker count or the order in which they finished.

Integrity: each scene's marker records the sha256 and size of the files it wrote, and the manifest
gathers them (`files`), maps each token to its scene (`token_scene`) and carries a `digest` of its
own content. Opening a finished dataset checks the digest (a dropped, duplicated or edited token
list is detected, and the manifest rebuilt from the markers) and each file's size (a truncated or
missing sample is regenerated, with its scene); `SampleDataset` checks each file's sha256 as it
reads it and regenerates the scene of a file that differs (`repair_scene`). Generation is
deterministic, so a regenerated file has the recorded hash; when it has not, the error names it.
"""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing as mp
import os
import sys
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from gfexp.configbase import Strict, parse_block
from gfexp.data.config import DataConfig
from gfexp.data.dataset import MANIFEST, encode_sample, manifest_digest, manifest_problem
from gfexp.data.filter import DEFAULT_FILTER_BY_PRESET, SceneFilter, judge_scene, resolve_filter
from gfexp.data.sources.base import SPLITS, DataSource
from gfexp.errors import UserError
from gfexp.io import file_sha256, npz_bytes, read_json, stale_temps, write_atomic, write_json
from gfexp.progress import progress
from gfexp.registry import DATASET

# Source files whose content defines what a generated sample is. Editing any of them changes the
# dataset hash, so a stale cache can never be read as if it were current (tests/data/test_sources.py
# checks that every pattern matches and that this module is among them).
_CODE_GLOBS = ("world/*.py", "data/contract.py", "data/records.py", "data/raster.py", "data/targets.py",
               "data/dataset.py", "data/sources/synthetic.py", "io.py")
# With a scene filter on, the scorer's code decides which scenes are kept: it joins the hash then.
_FILTER_CODE_GLOBS = ("data/filter.py", "eval/pdm.py", "eval/collision.py", "eval/comfort.py",
                      "eval/geometry.py", "eval/reference.py", "eval/config.py")


class GeneratorConfig(Strict):
    preset: Literal["tiny", "small", "paper"] = "tiny"
    split: Literal["train", "val", "test"] = "train"
    scenes: int = Field(16, ge=1, le=1_000_000)
    seed: int = Field(0, ge=0)
    samples_per_scene: int = Field(2, ge=1, le=8)  # tokens per episode, 0.5 s apart (two-frame EC)
    scenario_mix: dict[str, float] = {}  # empty = every scenario kind equally
    world: dict = {}  # gfexp.world.scenarios.WorldConfig fields
    sensors: dict = {}  # gfexp.world.sample.SensorConfig fields
    # The scene filter in effect: None keeps every scene; left out, the preset's default_filter.
    filter: SceneFilter | None = None

    @model_validator(mode="before")
    @classmethod
    def _preset_default_filter(cls, data):
        if isinstance(data, dict) and "filter" not in data:
            data = {**data, "filter": DEFAULT_FILTER_BY_PRESET.get(data.get("preset", "tiny"))}
        return data

    @field_validator("filter")
    @classmethod
    def _none_is_no_filter(cls, value: SceneFilter | None) -> SceneFilter | None:
        return value if value is not None and value.active else None  # one identity for "off"

    @classmethod
    def from_data_config(cls, cfg: DataConfig, split: str) -> "GeneratorConfig":
        if split not in SPLITS:
            raise UserError("unknown split", key="split", value=split, allowed=SPLITS)
        return cls(preset=cfg.preset, split=split, scenes=getattr(cfg, f"{split}_scenes"), seed=cfg.seed,
                   scenario_mix=cfg.scenario_mix, world=cfg.world, sensors=cfg.sensors,
                   filter=resolve_filter(cfg.filter, cfg.preset))

    @property
    def candidates(self) -> int:
        """Scene seeds generation may try: `scenes`, times the filter's attempt cap."""
        return self.scenes * (self.filter.max_attempts_per_scene if self.filter else 1)


PACKAGE = Path(__file__).resolve().parents[2]  # the `gfexp` folder


def fingerprinted_files(globs: tuple[str, ...] = _CODE_GLOBS, package: Path = PACKAGE) -> list[Path]:
    """The files under `package` that `globs` name, in hashing order."""
    return [file for pattern in globs for file in sorted(package.glob(pattern))]


def code_fingerprint(globs: tuple[str, ...] = _CODE_GLOBS, package: Path = PACKAGE) -> str:
    h = hashlib.sha256()
    for file in fingerprinted_files(globs, package):
        h.update(file.name.encode())
        h.update(file.read_bytes())
    return h.hexdigest()[:16]


def dataset_id(cfg: GeneratorConfig) -> str:
    identity = {"config": cfg.model_dump(), "code": code_fingerprint()}
    if cfg.filter is not None:
        identity["filter_code"] = code_fingerprint(_FILTER_CODE_GLOBS)
    canonical = json.dumps(identity, sort_keys=True)
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def dataset_dir(cfg: GeneratorConfig, root: str | Path) -> Path:
    return Path(root) / f"{cfg.preset}-{cfg.split}-{dataset_id(cfg)}"


def scene_seed(seed: int, split: str, index: int) -> int:
    """A stable per-scene seed; different splits never share a scene."""
    digest = hashlib.sha256(f"{seed}/{split}/{index}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def _components(cfg, *, file: str | None = None, prefix: str | None = None):
    """The world and sensor blocks of `cfg` (a GeneratorConfig or a DataConfig), validated with their
    owners' models; errors name the key (under `prefix`, `data` for an experiment's block)."""
    from gfexp.world.sample import SensorConfig
    from gfexp.world.scenarios import WorldConfig

    return [parse_block(model, values, key=".".join(filter(None, (prefix, key))), file=file)
            for key, model, values in (("world", WorldConfig, cfg.world), ("sensors", SensorConfig, cfg.sensors))]


def _marker(folder: Path, index: int) -> Path:
    return folder / "scenes" / f"{index:07d}.json"


def _read_marker(folder: Path, index: int) -> dict | None:
    """A finished candidate's marker (`kept` defaults to True for markers of unfiltered runs);
    None when it is missing or damaged (the scene is then generated again)."""
    marker = read_json(_marker(folder, index))
    if not isinstance(marker, dict) or not isinstance(marker.get("tokens"), list):
        return None
    return {"kept": True, **marker}


def _make_scene(job: tuple) -> tuple[int, bool]:
    """Worker: simulate one episode; unless the filter drops it, render and write its samples.

    Returns (index, kept). The marker is written last either way: a scene with a marker is
    complete on disk (kept: its samples and records exist; dropped: nothing else was written).
    """
    import torch

    from gfexp.data.contract import Preset
    from gfexp.world.sample import build_sample
    from gfexp.world.scenarios import generate_episode

    torch.set_num_threads(1)
    index, kind, seed, folder, cfg_json = job
    cfg = GeneratorConfig.model_validate_json(cfg_json)
    world, sensors = _components(cfg)
    preset = Preset.get(cfg.preset)
    records = generate_episode(kind, seed, samples=cfg.samples_per_scene, world=world)
    marker = {"kind": kind, "seed": seed}
    if cfg.filter is not None:
        verdict = judge_scene(records, cfg.filter)
        marker.update(kept=verdict.kept, trivial_score=verdict.score, trivial_scores=verdict.scores)
        if not verdict.kept:
            write_json(_marker(folder, index), {**marker, "tokens": []})
            return index, False
    tokens, files = [], {}
    for rec in records:
        feats, targs = build_sample(rec, preset, sensors=sensors, seed=seed)
        data = npz_bytes(encode_sample(feats, targs))
        write_atomic(folder / "samples" / f"{rec.token}.npz", data)
        files[f"samples/{rec.token}.npz"] = [hashlib.sha256(data).hexdigest(), len(data)]
        rec.save(folder / "records" / f"{rec.token}.npz")
        record = folder / "records" / f"{rec.token}.npz"
        files[f"records/{rec.token}.npz"] = [file_sha256(record), record.stat().st_size]
        tokens.append(rec.token)
    write_json(_marker(folder, index), {**marker, "tokens": tokens, "files": files})
    return index, True


def _finished(folder: Path, cfg: GeneratorConfig) -> dict[int, bool]:
    """Candidate index -> kept, for every candidate whose marker is on disk and intact."""
    out = {}
    for path in (folder / "scenes").glob("*.json"):
        if path.stem.isdigit() and int(path.stem) < cfg.candidates:
            marker = _read_marker(folder, int(path.stem))
            if marker is not None:
                out[int(path.stem)] = marker["kept"]
    return out


def _selection(cfg: GeneratorConfig, kept: dict[int, bool]) -> tuple[list[int] | None, int]:
    """(the first `scenes` kept candidates, or None while unknown; the length of the known prefix).

    `kept` maps finished candidates to their verdicts; the walk stops at the first unfinished one.
    """
    chosen = []
    for i in range(cfg.candidates):
        if i not in kept:
            return None, i
        if kept[i]:
            chosen.append(i)
            if len(chosen) == cfg.scenes:
                return chosen, i + 1
    return None, cfg.candidates


def _next_batch(cfg: GeneratorConfig, kept: dict[int, bool], jobs: int) -> list[int]:
    """Unfinished candidates to run next: enough, at the keep rate seen so far, to fill the split."""
    need = cfg.scenes - sum(kept.values())
    if cfg.filter is None:
        size = need
    else:
        rate = (sum(kept.values()) + 1) / (len(kept) + 2)  # Laplace: 1/2 before any verdict
        size = max(int(np.ceil(need / max(rate, 1.0 / cfg.filter.max_attempts_per_scene))), jobs)
    todo = [i for i in range(cfg.candidates) if i not in kept]
    return todo[:max(size, 1)]


def generate(cfg: GeneratorConfig, root: str | Path = "results/data", *, jobs: int | None = None,
             quiet: bool = False, key_prefix: str = "") -> Path:
    """Generate (or reuse, or finish) the dataset of `cfg` under `root`; returns its folder.

    Args:
        key_prefix: prepended to config keys named in errors (`data.` for an experiment's block).
    """
    from gfexp.world.scenarios import sample_kinds

    _components(cfg)  # fail on a bad world/sensor block or scenario mix before any work
    kinds = sample_kinds(cfg.scenario_mix, cfg.candidates, scene_seed(cfg.seed, cfg.split, -1))
    folder = dataset_dir(cfg, root)
    if _intact(folder):
        return folder
    for sub in ("samples", "records", "scenes"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
        for stale in stale_temps(folder / sub):  # a killed generation's half-written files
            stale.unlink(missing_ok=True)
    cfg_json = cfg.model_dump_json()
    kept = _finished(folder, cfg)
    jobs = max(1, jobs or os.cpu_count() or 1)
    bar = progress(total=cfg.scenes, desc=f"generate {folder.name}", stream=io.StringIO() if quiet else None)
    bar.update(min(sum(kept.values()), cfg.scenes))
    pool = None
    try:
        while True:
            chosen, tried = _selection(cfg, kept)
            if chosen is not None:
                break
            batch = _next_batch(cfg, kept, jobs)
            if not batch:
                raise _rejected_too_many(cfg, kept, key_prefix)
            if pool is None and min(jobs, len(batch)) > 1:
                pool = mp.get_context("fork").Pool(min(jobs, len(batch)))
            work = [(i, kinds[i], scene_seed(cfg.seed, cfg.split, i), folder, cfg_json) for i in batch]
            results = (map(_make_scene, work) if pool is None else
                       pool.imap_unordered(_make_scene, work, chunksize=max(1, len(work) // (jobs * 8))))
            n_kept = sum(kept.values())
            for index, ok in results:
                kept[index] = ok
                n_kept += ok
                if ok and n_kept <= cfg.scenes:
                    bar.update(1)
                if cfg.filter is not None:
                    bar.set_postfix_str(f"simulated {len(kept)}, dropped {len(kept) - n_kept}")
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    bar.close()
    _write_manifest(folder, cfg, chosen, tried)
    return folder


def _rejected_too_many(cfg: GeneratorConfig, kept: dict[int, bool], prefix: str) -> UserError:
    n_kept = sum(kept.values())
    return UserError(
        f"the scene filter kept only {n_kept} of {len(kept)} generated scenes, {cfg.scenes} were asked "
        f"for ({cfg.split} split); raise {prefix}filter.max_score or {prefix}filter.max_attempts_per_scene, "
        f"ask for fewer scenes, or set {prefix}filter: none",
        key=f"{prefix}filter.max_score", value=cfg.filter.max_score)


def _write_manifest(folder: Path, cfg: GeneratorConfig, chosen: list[int], tried: int) -> None:
    tokens, kinds, files, token_scene = [], {}, {}, {}
    for i in chosen:
        scene = _read_marker(folder, i)
        tokens += scene["tokens"]
        kinds[scene["kind"]] = kinds.get(scene["kind"], 0) + 1
        files.update(scene.get("files") or _hash_files(folder, scene["tokens"]))
        token_scene.update({t: i for t in scene["tokens"]})
    manifest = {"source": "synthetic", "config": cfg.model_dump(), "code": code_fingerprint(), "tokens": tokens,
                "scenario_counts": kinds, "filter": None, "complete": True, "files": files,
                "token_scene": token_scene}
    if cfg.filter is not None:
        tried_by_kind, dropped_by_kind = {}, {}
        for i in range(tried):
            scene = _read_marker(folder, i)
            tried_by_kind[scene["kind"]] = tried_by_kind.get(scene["kind"], 0) + 1
            if not scene["kept"]:
                dropped_by_kind[scene["kind"]] = dropped_by_kind.get(scene["kind"], 0) + 1
        manifest["filter"] = {
            "rule": cfg.filter.model_dump(), "scenes_tried": tried, "scenes_kept": len(chosen),
            "scenes_dropped": tried - len(chosen), "tried_by_kind": tried_by_kind,
            "dropped_by_kind": dropped_by_kind, "scenes": chosen,  # candidate indices kept
        }
    write_json(folder / MANIFEST, {**manifest, "digest": manifest_digest(manifest)})


def _hash_files(folder: Path, tokens: list[str]) -> dict[str, list]:
    """sha256 and size of a scene's files, for a marker written before markers recorded them."""
    rels = [f"{sub}/{t}.npz" for t in tokens for sub in ("samples", "records")]
    return {rel: [file_sha256(folder / rel), (folder / rel).stat().st_size] for rel in rels}


# ---- integrity ----------------------------------------------------------------------------------


def _intact(folder: Path) -> bool:
    """True when `folder` holds a finished dataset whose manifest and files are intact. A damaged
    manifest is removed (rebuilt from the markers by the caller), damaged scenes are regenerated."""
    manifest = read_json(folder / MANIFEST)
    if not (folder / MANIFEST).exists():
        return False
    problem = manifest_problem(manifest)
    if problem is not None:
        _warn(f"{folder / MANIFEST}: {problem}; rebuilding it from the scene markers")
        (folder / MANIFEST).unlink()
        return False
    for index in sorted(_damaged_scenes(folder, manifest)):
        _warn(f"{folder}: scene {index} has a missing or truncated file; generating it again")
        repair_scene(folder, manifest, index)
    return True


def _damaged_scenes(folder: Path, manifest: dict) -> set[int]:
    """Scenes with a file that is missing or of another size than recorded (cheap: stat only)."""
    bad = set()
    for rel, (_, size) in manifest["files"].items():
        path = folder / rel
        if not path.is_file() or path.stat().st_size != size:
            bad.add(manifest["token_scene"][Path(rel).stem])
    return bad


def repair_scene(folder: Path, manifest: dict, index: int) -> None:
    """Generate scene `index` of a finished dataset again and check its files against the manifest;
    a file that still differs is a UserError naming it (generation not reproducible here)."""
    cfg = GeneratorConfig.model_validate(manifest["config"])
    from gfexp.world.scenarios import sample_kinds

    kind = sample_kinds(cfg.scenario_mix, cfg.candidates, scene_seed(cfg.seed, cfg.split, -1))[index]
    _make_scene((index, kind, scene_seed(cfg.seed, cfg.split, index), folder, cfg.model_dump_json()))
    for rel, (sha, _) in manifest["files"].items():
        if manifest["token_scene"][Path(rel).stem] == index and file_sha256(folder / rel) != sha:
            raise UserError("generated again, but the file differs from the manifest's sha256 (other "
                            f"library versions?); delete {folder} to generate the dataset anew",
                            file=str(folder / rel))


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr, flush=True)


def ensure_dataset(cfg: DataConfig, split: str, *, jobs: int | None = None) -> Path:
    """The folder of `split` for an experiment's data block, generated on first use."""
    return generate(GeneratorConfig.from_data_config(cfg, split), cfg.root, jobs=jobs, key_prefix="data.")


@DATASET.register("synthetic")
class SyntheticSource(DataSource):
    """The procedural driving world, generated on first use and cached on disk."""

    def ensure(self, cfg, split: str) -> Path:
        return ensure_dataset(cfg, split)

    def dataset_id(self, cfg, split: str) -> str:
        return dataset_id(GeneratorConfig.from_data_config(cfg, split))

    def repair(self, folder: Path, manifest: dict, scene: int) -> None:
        repair_scene(folder, manifest, scene)

    def lidar_points(self, dataset, token: str) -> np.ndarray:
        """Re-cast from the record with the dataset's own sensor config and the record's seed: the
        very rays and noise behind the sample's LiDAR histogram."""
        from gfexp.world.sample import SensorConfig, lidar_points

        record = dataset.record(token)
        sensors = SensorConfig(**dataset.manifest["config"].get("sensors", {}))
        return lidar_points(record, dataset.preset, sensors=sensors, seed=record.seed)

    def check(self, cfg, *, file: str | None = None) -> None:
        """`data.world` and `data.sensors` against their owners' models (an unknown key gets a
        did-you-mean), and every kind of `data.scenario_mix` against the SCENARIO registry."""
        from gfexp.registry import SCENARIO

        if cfg.navsim:  # read by the navsim source only: here it would be silently ignored
            raise UserError("a `data.navsim` block is read by `data.source: navsim` only", file=file,
                            key="data.navsim", value=sorted(cfg.navsim), allowed=["{} with source synthetic"])
        _components(cfg, file=file, prefix="data")
        for kind, weight in cfg.scenario_mix.items():
            if kind not in SCENARIO:
                raise UserError("unknown scenario kind", file=file, key=f"data.scenario_mix.{kind}",
                                value=kind, allowed=SCENARIO.names())
            if weight < 0:
                raise UserError("a scenario weight must be >= 0", file=file,
                                key=f"data.scenario_mix.{kind}", value=weight)
        if cfg.scenario_mix and sum(cfg.scenario_mix.values()) <= 0:
            raise UserError("scenario weights sum to zero", file=file, key="data.scenario_mix",
                            value=dict(cfg.scenario_mix))

    def train_samples(self, cfg) -> int:
        """Samples of the train split: its scenes (a filter keeps exactly that many) x tokens each."""
        return cfg.train_scenes * GeneratorConfig.model_fields["samples_per_scene"].default

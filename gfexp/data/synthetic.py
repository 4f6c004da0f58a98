"""Generating the synthetic world's datasets: content-addressed, resumable, parallel.

A dataset is fully determined by its `GeneratorConfig` plus the code that generates it, so the
folder name is a hash of both: the same config reuses the same folder (never regenerated), a changed
world or sensor code gets a new one. Generation is per scene (one seeded episode -> `samples_per_scene`
tokens 0.5 s apart); each finished scene leaves a marker, so a killed run resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing as mp
import os
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError

from gfexp.configbase import Strict
from gfexp.data.config import DataConfig
from gfexp.data.dataset import MANIFEST, SampleDataset, encode_sample
from gfexp.errors import UserError
from gfexp.io import write_json, write_npz
from gfexp.progress import progress

SPLITS = ("train", "val", "test")
# Source files whose content defines what a generated sample is. Editing any of them changes the
# dataset hash, so a stale cache can never be read as if it were current.
_CODE_GLOBS = ("world/*.py", "data/contract.py", "data/dataset.py", "data/synthetic.py", "io.py")


class GeneratorConfig(Strict):
    preset: Literal["tiny", "paper"] = "tiny"
    split: Literal["train", "val", "test"] = "train"
    scenes: int = Field(16, ge=1, le=1_000_000)
    seed: int = Field(0, ge=0)
    samples_per_scene: int = Field(2, ge=1, le=8)  # tokens per episode, 0.5 s apart (two-frame EC)
    scenario_mix: dict[str, float] = {}  # empty = every scenario kind equally
    world: dict = {}  # gfexp.world.scenarios.WorldConfig fields
    sensors: dict = {}  # gfexp.world.sample.SensorConfig fields

    @classmethod
    def from_data_config(cls, cfg: DataConfig, split: str) -> "GeneratorConfig":
        if split not in SPLITS:
            raise UserError("unknown split", key="split", value=split, allowed=SPLITS)
        return cls(preset=cfg.preset, split=split, scenes=getattr(cfg, f"{split}_scenes"), seed=cfg.seed,
                   scenario_mix=cfg.scenario_mix, world=cfg.world, sensors=cfg.sensors)


def code_fingerprint() -> str:
    package = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pattern in _CODE_GLOBS:
        for file in sorted(package.glob(pattern)):
            h.update(file.name.encode())
            h.update(file.read_bytes())
    return h.hexdigest()[:16]


def dataset_id(cfg: GeneratorConfig) -> str:
    canonical = json.dumps({"config": cfg.model_dump(), "code": code_fingerprint()}, sort_keys=True)
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def dataset_dir(cfg: GeneratorConfig, root: str | Path) -> Path:
    return Path(root) / f"{cfg.preset}-{cfg.split}-{dataset_id(cfg)}"


def scene_seed(seed: int, split: str, index: int) -> int:
    """A stable per-scene seed; different splits never share a scene."""
    digest = hashlib.sha256(f"{seed}/{split}/{index}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def _components(cfg: GeneratorConfig):
    """Validate the world and sensor blocks with their owners' models; errors name the key."""
    from gfexp.world.sample import SensorConfig
    from gfexp.world.scenarios import WorldConfig

    built = []
    for key, model, values in (("world", WorldConfig, cfg.world), ("sensors", SensorConfig, cfg.sensors)):
        try:
            built.append(model(**values))
        except ValidationError as exc:
            err = exc.errors()[0]
            dotted = ".".join([key, *map(str, err["loc"])])
            raise UserError(err["msg"], key=dotted, value=err.get("input")) from None
    return built


def _make_scene(job: tuple) -> tuple[int, list[str]]:
    """Worker: simulate one episode, render its samples, write them. Returns (index, tokens)."""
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
    tokens = []
    for rec in records:
        feats, targs = build_sample(rec, preset, sensors=sensors, seed=seed)
        write_npz(folder / "samples" / f"{rec.token}.npz", encode_sample(feats, targs))
        rec.save(folder / "records" / f"{rec.token}.npz")
        tokens.append(rec.token)
    # The marker is written last: a scene with a marker is complete on disk.
    write_json(folder / "scenes" / f"{index:07d}.json", {"kind": kind, "seed": seed, "tokens": tokens})
    return index, tokens


def generate(cfg: GeneratorConfig, root: str | Path = "results/data", *, jobs: int | None = None,
             quiet: bool = False) -> Path:
    """Generate (or reuse, or finish) the dataset of `cfg` under `root`; returns its folder."""
    from gfexp.world.scenarios import sample_kinds

    _components(cfg)  # fail on a bad world/sensor block or scenario mix before any work
    kinds = sample_kinds(cfg.scenario_mix, cfg.scenes, scene_seed(cfg.seed, cfg.split, -1))
    folder = dataset_dir(cfg, root)
    if (folder / MANIFEST).exists() and json.loads((folder / MANIFEST).read_text()).get("complete"):
        return folder
    for sub in ("samples", "records", "scenes"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    cfg_json = cfg.model_dump_json()
    todo = [(i, kinds[i], scene_seed(cfg.seed, cfg.split, i), folder, cfg_json)
            for i in range(cfg.scenes) if not (folder / "scenes" / f"{i:07d}.json").exists()]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    bar = progress(total=cfg.scenes, desc=f"generate {folder.name}", stream=io.StringIO() if quiet else None)
    bar.update(cfg.scenes - len(todo))
    if jobs == 1:
        for job in todo:
            _make_scene(job)
            bar.update(1)
    else:
        with mp.get_context("fork").Pool(jobs) as pool:
            for _ in pool.imap_unordered(_make_scene, todo, chunksize=max(1, len(todo) // (jobs * 8))):
                bar.update(1)
    bar.close()
    _write_manifest(folder, cfg)
    return folder


def _write_manifest(folder: Path, cfg: GeneratorConfig) -> None:
    tokens, kinds = [], {}
    for i in range(cfg.scenes):
        scene = json.loads((folder / "scenes" / f"{i:07d}.json").read_text())
        tokens += scene["tokens"]
        kinds[scene["kind"]] = kinds.get(scene["kind"], 0) + 1
    write_json(folder / MANIFEST, {
        "config": cfg.model_dump(), "code": code_fingerprint(), "tokens": tokens,
        "scenario_counts": kinds, "complete": True,
    })


def ensure_dataset(cfg: DataConfig, split: str, *, jobs: int | None = None) -> Path:
    """The folder of `split` for an experiment's data block, generated on first use."""
    return generate(GeneratorConfig.from_data_config(cfg, split), cfg.root, jobs=jobs)


def open_split(cfg: DataConfig, split: str) -> SampleDataset:
    return SampleDataset(ensure_dataset(cfg, split))

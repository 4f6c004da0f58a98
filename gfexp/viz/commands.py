"""`gfexp viz`: rerun recordings (.rrd) of samples and of what a trained model made of them.

    gfexp viz results/runs/<id> --scenes 8 -o out.rrd     # a run's view of its first 8 test scenes
    gfexp viz results/runs/<id> --split val --scenes 2     # ... of another split
    gfexp viz TOKEN -o sample.rrd [--data results/data]    # one dataset sample, no model
    gfexp viz TOKEN --run results/runs/<id>                # one sample and that run's view of it

A run is a folder with config.yaml and checkpoint.pt, or a checkpoint file (with --config); its
split is the one its data config generates (made on first use, as `gfexp eval` does), and the
scenes are the split's first N samples in token order, one step each of the `scene` timeline.
The entity tree is in `gfexp/viz/rerun.py`. Open the file with `rerun out.rrd`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gfexp.errors import UserError, check_choice

DEFAULT_SCENES = 8  # without --scenes: this many, or the whole split when it is smaller
DEFAULT_OUTPUT = {"run": "viz.rrd", "token": "sample.rrd"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", metavar="RUN_OR_TOKEN",
                        help="a run folder or checkpoint (its model's view of --scenes scenes), or a sample token")
    parser.add_argument("--scenes", type=int, default=None,
                        help=f"with a run: how many scenes of the split, in token order (default {DEFAULT_SCENES} "
                             "or the whole split when smaller)")
    parser.add_argument("--split", default=None,
                        help="with a run: train, val or test (default: the config's eval.split)")
    parser.add_argument("--run", default=None, metavar="RUN", help="with a TOKEN: also this run's view of the sample")
    parser.add_argument("--config", default=None, help="experiment YAML (default: config.yaml beside the checkpoint)")
    parser.add_argument("-o", "--output", default=None,
                        help=f"the .rrd to write (default {DEFAULT_OUTPUT['run']} for a run, "
                             f"{DEFAULT_OUTPUT['token']} for a token)")
    parser.add_argument("--data", default="results/data",
                        help="with a TOKEN: a dataset folder, or a root holding several")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if available)")


def main(args: argparse.Namespace) -> int:
    ds, tokens, planner, kind = (_from_run if looks_like_run(args.target) else _from_token)(args)
    output = Path(args.output or DEFAULT_OUTPUT[kind])
    write_recording(output, ds, tokens, planner)
    print(f"wrote {output}: {len(tokens)} scene(s){'' if planner is None else ' with the model'} "
          f"(open with: rerun {output})")
    return 0


def looks_like_run(target: str) -> bool:
    """Tokens are `<kind>-<seed>-<i>` and never hold a path separator or a .pt suffix."""
    return Path(target).exists() or "/" in target or target.endswith(".pt")


def _from_run(args):
    from gfexp.data import SPLITS, open_split

    if args.run is not None:
        raise UserError("--run goes with a TOKEN; RUN_OR_TOKEN already names a run", key="--run", value=args.run)
    cfg, ckpt = resolve_run(args.target, args.config, key="RUN_OR_TOKEN")
    if args.scenes is not None and args.scenes < 1:
        # before the split is opened: opening can generate it, and bad input must write nothing
        raise UserError("must be at least 1", key="--scenes", value=args.scenes, allowed=["1 or more"])
    split = check_choice(args.split or cfg.eval.split, SPLITS, key="--split")
    ds = open_split(cfg.data, split)
    n = scene_count(args.scenes, len(ds), split)
    return ds, ds.tokens[:n], _load(cfg, ckpt, ds, args.device), "run"


def _from_token(args):
    from gfexp.data.commands import find_token

    for flag, value in (("--scenes", args.scenes), ("--split", args.split)):
        if value is not None:
            raise UserError("goes with a run; a TOKEN is one sample of its dataset", key=flag, value=value)
    ds = find_token(args.target, args.data)
    planner = None
    if args.run is not None:
        cfg, ckpt = resolve_run(args.run, args.config, key="--run")
        planner = _load(cfg, ckpt, ds, args.device)
    return ds, [args.target], planner, "token"


def resolve_run(path: str, config: str | None, *, key: str):
    """(experiment config, checkpoint) of a run folder or checkpoint; a missing one names `key`."""
    from gfexp.eval.commands import resolve_target

    if not Path(path).exists():
        raise UserError("no such run folder or checkpoint", key=key, value=path,
                        allowed=["a run folder (config.yaml + checkpoint.pt)", "a checkpoint file"])
    cfg, ckpt, _ = resolve_target(path, config)
    return cfg, ckpt


def scene_count(asked: int | None, available: int, split: str) -> int:
    """--scenes checked against the split's size (1 ..= size); None takes the default."""
    if asked is None:
        return min(DEFAULT_SCENES, available)
    if not 1 <= asked <= available:
        raise UserError(f"the {split} split holds {available} scene(s)", key="--scenes", value=asked,
                        allowed=[f"1..{available}"])
    return asked


def _load(cfg, ckpt, ds, device: str | None):
    import torch

    from gfexp.eval.commands import load_planner

    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    return load_planner(cfg.model, ckpt, ds.preset, dev)


def write_recording(path: Path, ds, tokens: list[str], planner=None) -> None:
    """One `scene` timeline step per token: the sample, its scene and LiDAR points, and with a
    planner its view. The LiDAR points are the dataset's source's (`DataSource.lidar_points`: the
    synthetic world re-casts them with the dataset's sensor config and the record's seed, the very
    rays and noise behind the sample's histogram); a source that keeps none logs no points."""
    from gfexp.viz.model import model_view
    from gfexp.viz.rerun import (close_recording, log_info, log_lidar, log_model_view, log_sample,
                                 log_scene, log_statics, open_recording)
    from gfexp.data.sources.base import manifest_source

    source = manifest_source(ds.path, ds.manifest)
    path.parent.mkdir(parents=True, exist_ok=True)
    stream = open_recording(path)
    log_statics(stream)
    for step, token in enumerate(tokens):
        stream.set_time("scene", sequence=step)
        feats, targs = ds[ds.index_of(token)]
        record = ds.record(token)
        log_info(stream, record)
        log_sample(stream, feats, targs)
        log_scene(stream, record)
        points = source.lidar_points(ds, token)
        if points is not None:
            log_lidar(stream, points)
        if planner is not None:
            log_model_view(stream, model_view(planner, feats))
    close_recording(stream)

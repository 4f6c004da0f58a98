"""`gfexp navsim predict|export`: per-token trajectories of NAVSIM scenes, and the submission pickle
of the NAVSIM version a leaderboard runs (`gfexp.integrations.navsim_export`, docs/navsim.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gfexp.errors import UserError

NAVSIM_SPLITS = ("navtest", "navhard")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    pred = sub.add_parser("predict", help="plan every scene of a converted NAVSIM split; write per-token trajectories")
    pred.add_argument("target", nargs="?", metavar="RUN_OR_CHECKPOINT",
                      help="a run folder (config.yaml + checkpoint.pt) or checkpoint; leave out with --planner")
    pred.add_argument("--planner", default=None, help="a registered baseline planner instead of a run")
    pred.add_argument("--config", default=None, help="experiment YAML with a data.source: navsim block "
                                                     "(default: the run's config.yaml)")
    pred.add_argument("--split", default="test", help="gfexp split of data.navsim.splits (default test)")
    pred.add_argument("--navsim-split", default="navtest", choices=NAVSIM_SPLITS,
                      help="what the split is, recorded in the file: navtest (one stage) | navhard (two stages)")
    pred.add_argument("--postproc", default=None, help="registered post-processor applied first")
    pred.add_argument("--device", default=None, help="cpu, cuda (default: cuda if available)")
    pred.add_argument("--synthetic-scenes", default=None,
                      help="navhard's second stage: the synthetic_scene_pickles folder (navhard_two_stage/)")
    pred.add_argument("--synthetic-sensor-blobs", default=None,
                      help="the sensor_blobs folder of those synthetic scenes")
    pred.add_argument("--out", default="predictions.json", help="predictions file to write")
    exp = sub.add_parser("export", help="write a NAVSIM submission pickle from a predictions file")
    exp.add_argument("predictions", help="a `gfexp navsim predict` file")
    exp.add_argument("--version", default="v2", choices=("v1.1", "v2"),
                     help="NAVSIM version the leaderboard runs: v1.1 (navtest, `predictions`) | "
                          "v2 (first/second stage predictions)")
    exp.add_argument("--second-stage", default=None, help="predictions file of the second stage (navhard, v2)")
    for flag in ("team-name", "authors", "email", "institution", "country"):
        exp.add_argument(f"--{flag}", required=True)
    exp.add_argument("--out", default="submission.pkl")


def main(args: argparse.Namespace) -> int:
    if args.action == "predict":
        print(predict_command(args))
    else:
        print(export_command(args))
    return 0


def predict_command(args) -> Path:
    import numpy as np

    from gfexp.data.dataset import SampleDataset
    from gfexp.data.sources.base import ensure_split
    from gfexp.integrations.navsim_export import write_predictions

    if (args.target is None) == (args.planner is None):
        raise UserError("give a run (RUN_OR_CHECKPOINT) or --planner, one of them", key="--planner")
    import torch

    if args.planner is not None:
        from gfexp.eval.commands import planner_config
        from gfexp.eval.planners import build_planner, plan_split, planner_block, planner_class
        from gfexp.postproc.base import build_postproc

        planner_class(args.planner, key="--planner")
        cfg, _ = planner_config(args.config, args.planner)
        _navsim_data(cfg, args.config)
        spec = planner_block(cfg, args.planner)
        model = build_planner(spec, seed=cfg.seed, eval_cfg=cfg.eval)
        if model.learns:
            model.fit(SampleDataset(ensure_split(cfg.data, "train")))
        dataset = SampleDataset(ensure_split(cfg.data, args.split))
        post = build_postproc(args.postproc or cfg.eval.postproc)
        plans = plan_split(model, dataset, batch_size=cfg.eval.batch_size, postproc=post, name=spec.name)
        what = f"planner {spec.name}"

        def plan_features(feats):
            if model.uses_records:
                raise UserError("this planner needs scene records, which synthetic scenes have not",
                                key="--planner", value=spec.name)
            plan = torch.from_numpy(np.asarray(model.plan(feats, None), dtype=np.float64))
            return plan if post is None else post(plan.float(), feats.status).double()
    else:
        from gfexp.eval.commands import load_planner, predict, resolve_target
        from gfexp.postproc.base import build_postproc

        cfg, ckpt, _ = resolve_target(args.target, args.config)
        _navsim_data(cfg, args.config)
        dataset = SampleDataset(ensure_split(cfg.data, args.split))
        dev = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
        planner = load_planner(cfg.model, ckpt, dataset.preset, dev)
        post = build_postproc(args.postproc or cfg.eval.postproc)
        plans, _ = predict(planner, dataset, batch_size=cfg.eval.batch_size, postproc=post, miou=False, device=dev)
        what = f"checkpoint {ckpt}"

        def plan_features(feats):
            with torch.no_grad():
                traj = planner(feats.to(dev), build_map=False).trajectory
                if post is not None:
                    traj = post(traj, feats.status.to(traj.device))
            return traj.detach().double().cpu()
    first = {t: np.asarray(p) for t, p in zip(dataset.tokens, plans)}
    second = {}
    if args.synthetic_scenes:
        second = _second_stage(cfg, args, dataset.preset, plan_features)
    elif args.navsim_split == "navhard":
        print("warning: no --synthetic-scenes: the file's second stage is empty (navhard has two stages)",
              file=sys.stderr)
    return write_predictions(args.out, first, second, navsim_split=args.navsim_split,
                             meta={"source": what, "dataset": str(dataset.path), "split": args.split})


def _second_stage(cfg, args, preset, plan_features) -> dict:
    """Plans of navhard's synthetic scenes, from their current frame's sensors (no records)."""
    from gfexp.data.contract import Features
    from gfexp.data.sources.navsim import features as F
    from gfexp.data.sources.navsim.formats import load_scene_filter
    from gfexp.data.sources.navsim.source import navsim_config
    from gfexp.data.sources.navsim.synthetic_scenes import load_synthetic_scene, scene_inputs, select
    from gfexp.progress import progress

    if not args.synthetic_sensor_blobs:
        raise UserError("--synthetic-scenes needs --synthetic-sensor-blobs", key="--synthetic-sensor-blobs")
    nc = navsim_config(cfg.data)
    spec = load_scene_filter(nc.splits[args.split].scene_filter)
    chosen = select(args.synthetic_scenes, spec)
    out = {}
    for token, path in progress(chosen, desc="planning synthetic scenes"):
        frame, images, points = scene_inputs(load_synthetic_scene(path), args.synthetic_sensor_blobs)
        feats = Features.collate([F.features(frame, images, points, preset)])
        out[token] = plan_features(feats)[0].numpy()
    return out


def _navsim_data(cfg, file) -> None:
    if cfg.data.source != "navsim":
        raise UserError("predictions for NAVSIM come from NAVSIM scenes: the config needs data.source navsim "
                        "(docs/navsim.md)", file=file, key="data.source", value=cfg.data.source, allowed=["navsim"])


def export_command(args) -> Path:
    from gfexp.integrations.navsim_export import read_predictions, write_submission

    preds = read_predictions(args.predictions)
    second = read_predictions(args.second_stage)["first_stage"] if args.second_stage else None
    if args.version == "v1.1" and (preds["second_stage"] or second):
        raise UserError("NAVSIM v1.1 submissions have one stage", key="--second-stage", value=args.second_stage)
    meta = {"team_name": args.team_name, "authors": args.authors, "email": args.email,
            "institution": args.institution, "country / region": args.country}
    return write_submission(args.out, preds, version=args.version, metadata=meta, second=second)

"""`gfexp eval RUN_OR_CHECKPOINT --split test`: run a trained planner over a split and score it;
`gfexp eval --planner NAME --split test`: the same for a baseline planner (PLANNER registry).

    gfexp eval results/runs/<id>                 # a run folder: config.yaml + checkpoint.pt
    gfexp eval results/runs/<baseline run id>    # a baseline run's folder: its config's planner
    gfexp eval results/runs/<id> --postproc smooth           # a new record in <run>/eval/<key>/
    gfexp eval path/to/checkpoint.pt --split val --no-human-filter --out DIR
    gfexp eval --planner constant_velocity --split test          # data: the default config's
    gfexp eval --planner ego_mlp --config sweeps/baselines.yaml --json   # that sweep's data + params
    gfexp eval results/runs/<id> eval.human_filter=false data.test_scenes=8   # key=value overrides
    gfexp eval --planner ego_mlp planner.params.epochs=5 seed=1          # (data.*, eval.*; + planner.*, seed)
    gfexp eval results/runs/<id> --closed-loop [--routes default]       # drive routes (gfexp.eval.closed_loop)
    gfexp eval --planner pdm_closed --closed-loop eval.closed_loop.penalties.vehicle=0.5

Every evaluation of a run is its own record (`gfexp.eval.records`): `eval/<key>/` beside the
checkpoint (or `--out DIR/<key>/`) holding `eval.json` (what defines it), `metrics.json` (flat
{name: float}: every sub-metric mean, PDMS, EPDMS, map mIoU and IoU per class, counts) and
`scenes.csv` (one row per scene: it feeds seed statistics and failure mining). The run's own
`metrics.json` / `scenes.csv`, written once when it was trained, are never rewritten, and an
evaluation whose definition is already recorded (the run's own included) is reported from its
record, not recomputed. Prints a summary (`--json`: the metrics as one JSON object). Baselines
write into `--out` (default `results/baselines/<planner>-<split>-<dataset id>/`).
`evaluate(...)` and `gfexp.eval.planners.evaluate_planner(...)` write one evaluation into a folder
for the orchestration runner; both score through `score_plans`.
Every record also holds `eval_config.yaml`, the config it was scored under (overrides and flags
applied).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gfexp.errors import UserError
from gfexp.eval import records
from gfexp.io import read_json, write_atomic, write_json
from gfexp.progress import progress

# torch and the scorer (which imports torch) are imported where they are used, so that
# `gfexp eval --help` does not wait two seconds for torch.
if TYPE_CHECKING:
    import torch

    from gfexp.eval.pdm import ScoreRow

METRICS_JSON = "metrics.json"
SCENES_CSV = "scenes.csv"
CHECKPOINT = "checkpoint.pt"
CONFIG = "config.yaml"


# ---- the core, called by the runner --------------------------------------------------------


def evaluate(exp_cfg, checkpoint_path, out_dir, *, split: str | None = None, postproc=None,
             human_filter: bool | None = None, device: str | None = None,
             definition: dict | None = None) -> dict[str, float]:
    """Predict, score and write the results of one checkpoint on one split into `out_dir`.

    Args:
        exp_cfg: the resolved `ExperimentConfig` (data, model and eval blocks are used).
        checkpoint_path: a training checkpoint (`gfexp.train` format, weights under "model").
        out_dir: where `metrics.json`, `scenes.csv` and `eval.json` (the definition) go.
        split, postproc, human_filter: override the config's `eval.split`, `eval.postproc` (a name,
            a {name, params} block or 'none') and `eval.human_filter`.
        definition: this evaluation's `records.definition` when the caller has it (it hashed the
            checkpoint already); else computed here.
    Returns:
        The flat metrics written to `metrics.json` (finite floats only).
    """
    import torch

    from gfexp.data import open_split
    from gfexp.postproc.base import build_postproc

    cfg = effective_config(exp_cfg, split=split, postproc=postproc, human_filter=human_filter)
    ecfg = cfg.eval
    post = build_postproc(ecfg.postproc)
    defn = definition or records.definition(_resolved(cfg), checkpoint=records.file_digest(checkpoint_path))
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if ecfg.closed_loop is not None:  # drive the routes: no dataset, no open-loop scoring
        from gfexp.data.contract import Preset
        from gfexp.eval.closed_loop import model_driver, run_closed_loop

        planner = load_planner(cfg.model, checkpoint_path, Preset.get(cfg.data.preset), dev)
        return run_closed_loop(cfg, model_driver(planner, post, dev), out_dir, definition=defn)
    dataset = open_split(cfg.data, ecfg.split)
    planner = load_planner(cfg.model, checkpoint_path, dataset.preset, dev)
    plans, cm = predict(planner, dataset, batch_size=ecfg.batch_size, postproc=post, miou=ecfg.miou, device=dev)
    return score_plans(cfg, dataset, plans, out_dir, cm=cm, definition=defn)


def effective_config(exp_cfg, *, split: str | None = None, postproc=None, human_filter: bool | None = None):
    """`exp_cfg` with its eval block overridden where an argument is given (see `evaluate`)."""
    from gfexp.config import load_experiment

    if split is None and postproc is None and human_filter is None:
        return exp_cfg
    resolved = records.with_eval(_resolved(exp_cfg), split=split, postproc=postproc, human_filter=human_filter)
    return load_experiment(resolved, check_components=False)


def _resolved(cfg) -> dict:
    from gfexp.config import resolved_dict

    return resolved_dict(cfg)


def evaluate_record(exp_cfg, checkpoint_path, run_dir, *, records_root=None, split: str | None = None,
                    postproc=None, human_filter: bool | None = None,
                    device: str | None = None) -> tuple[dict[str, float], Path, bool]:
    """One evaluation of a checkpoint as an immutable record (`gfexp.eval.records`).

    The record goes to `records_root/<key>` (default `run_dir/eval/<key>`); if the definition is
    already recorded there, or is the run's own evaluation as trained, nothing is computed or
    written. Returns (metrics, the record's folder, whether it already existed).
    """
    from gfexp.config import check_postproc

    if postproc not in (None, "none"):
        check_postproc(postproc, key="--postproc")  # a bad name fails before hashing a checkpoint
    cfg = effective_config(exp_cfg, split=split, postproc=postproc, human_filter=human_filter)
    defn = records.definition(_resolved(cfg), checkpoint=records.file_digest(checkpoint_path))
    return _record(run_dir, records_root, defn,
                   lambda tmp: evaluate(cfg, checkpoint_path, tmp, device=device, definition=defn))


def _record(run_dir, records_root, defn: dict, produce) -> tuple[dict[str, float], Path, bool]:
    """The record of `defn`: found, or produced into a staging folder and renamed into place."""
    key = records.record_key(defn)
    found = records.find(run_dir, key, records_root)
    if found is not None:
        return read_json(found / METRICS_JSON), found, True
    root = Path(records_root) if records_root is not None else Path(run_dir) / records.EVAL_DIR
    with records.staging(root, key) as tmp:
        produce(tmp)
    return read_json(root / key / METRICS_JSON), root / key, False


def evaluate_sweep(sweep, store, *, device: str | None = None) -> list[str]:
    """Record every evaluation a sweep's table shows of its finished runs that is not recorded under
    today's definition (its `evals:` levels; a run's own evaluation made by an older scorer), as
    `gfexp run` does after training. Returns one error line per evaluation that failed."""
    from gfexp.config import load_experiment

    todo = records.stale_evaluations(sweep, store)
    errors = []
    for i, run in enumerate(todo):
        label = ", ".join(f"{k}={v}" for k, v in run.axes.items())
        print(f"evaluating {run.id} [{label}] ({i + 1}/{len(todo)})", flush=True)
        cfg = load_experiment({**run.config, "eval": records.shown_evaluation(run)}, check_components=False)
        try:
            record_run(cfg, store.run_dir(run.id), device=device)
        except Exception as exc:  # noqa: BLE001 - one failed evaluation must not stop the others
            errors.append(f"evaluation of {run.id} [{label}] failed: {type(exc).__name__}: {exc}")
    return errors


def record_costs(sweep, store) -> list[str]:
    """Measure the inference cost of every finished run of a sweep whose table shows it but which
    was trained without it (`records.missing_costs`), as a record under the run's `eval/` (never
    over the run's own files). Returns one error line per measurement that failed."""
    from gfexp.config import load_experiment
    from gfexp.eval.cost import inference_cost

    todo = records.missing_costs(sweep, store)
    errors = []
    for i, run in enumerate(todo):
        print(f"measuring the inference cost of {run.id} ({i + 1}/{len(todo)})", flush=True)
        defn = records.cost_definition(run.config)
        try:
            cfg = load_experiment(run.config, check_components=False)
            _record(store.run_dir(run.id), None, defn, lambda tmp: _write_cost(tmp, defn, inference_cost(cfg)))
        except Exception as exc:  # noqa: BLE001 - one failed measurement must not stop the others
            errors.append(f"inference cost of {run.id} failed: {type(exc).__name__}: {exc}")
    return errors


def _write_cost(out: Path, defn: dict, figures: dict[str, float]) -> None:
    from gfexp.runner import environment

    records.write_definition(out, {**defn, "measured_on": environment()})
    write_json(out / records.METRICS_JSON, figures)


def record_run(cfg, run_dir: Path, *, device: str | None = None) -> tuple[dict[str, float], Path, bool]:
    """Record the evaluation `cfg.eval` of a finished run: its checkpoint, or its baseline planner."""
    if cfg.planner is None:
        return evaluate_record(cfg, Path(run_dir) / CHECKPOINT, run_dir, device=device)
    from gfexp.eval.planners import evaluate_planner

    defn = records.definition(_resolved(cfg), checkpoint=None)
    return _record(run_dir, None, defn, lambda tmp: evaluate_planner(cfg, tmp, split=cfg.eval.split))


def score_plans(exp_cfg, dataset, plans, out_dir, *, cm=None, human_filter: bool | None = None,
                extra: dict[str, float] | None = None, definition: dict | None = None) -> dict[str, float]:
    """Score plans [S, 8, 3] (token order) on the dataset's scene records and write the results.

    Shared by checkpoint evaluation (`evaluate`) and baseline evaluation
    (`gfexp.eval.planners.evaluate_planner`), so both rows of a table are scored and written alike.

    Args:
        exp_cfg: its eval block gives the scorer, the reference and the METRIC entries.
        cm: the map ConfusionMatrix (adds mIoU and per-class IoU), or None.
        human_filter: default `exp_cfg.eval.human_filter`.
        extra: more figures for `metrics.json` (e.g. `params_m`).
        definition: what defines this evaluation (`gfexp.eval.records.definition`), written as
            `eval.json` beside the results.
    Returns:
        The flat metrics written to `out_dir/metrics.json`.
    """
    from gfexp.eval.metrics import extra_metrics
    from gfexp.eval.pdm import aggregate

    rows = score_rows(exp_cfg, dataset, plans, human_filter=human_filter)
    metrics = {**flat_metrics(aggregate(rows), cm), **extra_metrics(exp_cfg.eval.metrics, rows), **(extra or {})}
    write_results(Path(out_dir), metrics, rows)
    if definition is not None:
        records.write_definition(out_dir, definition)
    return metrics


def score_rows(exp_cfg, dataset, plans, *, human_filter: bool | None = None) -> list[ScoreRow]:
    """Per-scene rows of plans [S, 8, 3] (token order) under the config's scorer, reference and human
    filter (`human_filter` overrides `eval.human_filter`): the one scoring setup of every command."""
    from gfexp.eval.pdm import score_split

    ecfg = exp_cfg.eval
    scorer = ecfg.scorer.model_copy(update={"human_filter": ecfg.human_filter if human_filter is None
                                            else human_filter})
    records = [dataset.record(t) for t in dataset.tokens]
    return score_split(records, plans, config=scorer, reference=ecfg.reference)


def load_planner(model_cfg, checkpoint_path, preset, device: torch.device):
    """Build the planner of `model_cfg` and load the checkpoint's weights (eval mode)."""
    from gfexp.models.planner import build_planner
    from gfexp.train import load_checkpoint

    state = load_checkpoint(checkpoint_path, device)
    planner = build_planner(model_cfg, preset)  # the cascade anchors come back with the weights
    try:
        planner.load_state_dict(state["model"])
    except (KeyError, RuntimeError) as exc:
        raise UserError(f"checkpoint does not fit the model config: {str(exc).splitlines()[0]}",
                        file=str(checkpoint_path), key="model") from None
    return planner.to(device).eval()


def predict(planner, dataset, *, batch_size: int, postproc=None, miou: bool = True,
            device: torch.device | None = None):
    """Plans [S, 8, 3] (numpy) for every sample, and the map confusion matrix (or None); `device`
    default CPU."""
    import torch

    from gfexp.eval.miou import ConfusionMatrix

    device = device or torch.device("cpu")
    cm = ConfusionMatrix() if miou else None
    plans = []
    with torch.no_grad():
        for feats, targs in batches(dataset, batch_size, desc="predicting"):
            out = planner(feats.to(device), build_map=miou)
            traj = out.trajectory
            if postproc is not None:
                traj = postproc(traj, feats.status.to(traj.device))
            plans.append(traj.detach().double().cpu().numpy())
            bev = out.bev_probs if out.bev_probs is not None else out.bev_logits
            if cm is not None and bev is not None:
                cm.update(bev, targs.bev_semantic)
    if cm is not None and cm.counts.sum() == 0:
        cm = None  # the planner has no map head
    return (np.concatenate(plans) if plans else np.zeros((0, 8, 3))), cm


def batches(dataset, batch_size: int, *, desc: str):
    """Collated (Features, Targets) batches of a dataset in token order, with a progress bar."""
    from gfexp.data.contract import collate

    bar = progress(total=len(dataset), desc=desc)
    for i in range(0, len(dataset), batch_size):
        feats, targs = collate([dataset[j] for j in range(i, min(i + batch_size, len(dataset)))])
        yield feats, targs
        bar.update(len(targs.token))
    bar.close()


def flat_metrics(agg: dict, cm) -> dict[str, float]:
    """Aggregates + map IoUs as finite floats (a class never seen has no IoU and is left out)."""
    out = {k: float(v) for k, v in agg.items()}
    if cm is not None:
        out.update({k: v for k, v in cm.summary().items() if np.isfinite(v)})
    return out


def write_results(out_dir: Path, metrics: dict, rows: list[ScoreRow]) -> None:
    """`metrics.json` and `scenes.csv` of scored open-loop plans."""
    from gfexp.eval.pdm import ROW_FIELDS

    write_table(out_dir, metrics, ROW_FIELDS, [r.as_dict() for r in rows])


def write_table(out_dir: Path, metrics: dict, fields, rows: list[dict]) -> None:
    """`metrics.json` and `scenes.csv` (one row per scene or route, columns `fields`), each written
    to a temp file and renamed: the store's per-scene file that seed statistics and the bootstrap read."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields))
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(out_dir / SCENES_CSV, buf.getvalue())
    write_json(out_dir / METRICS_JSON, metrics)


def summary(metrics: dict) -> str:
    """A short table: scores (in %), sub-metrics, mIoU, counts; closed loop: DS, RC, IP, SR,
    per-ability success (in %), infractions per km (as is)."""
    from gfexp.eval.closed_loop import ABILITIES
    from gfexp.eval.pdm import SUBMETRICS

    keys = ["epdms", "pdms", *SUBMETRICS, "miou", "scenes", "scenes_with_prev", "filtered_scenes",
            "ds", "rc", "ip", "sr", *[f"ability/{a}" for a in ABILITIES], "ability/mean",
            "infractions_per_km", "routes"]
    rows = [(k, metrics[k]) for k in keys if k in metrics]
    width = max(len(k) for k, _ in rows)
    counts = {"scenes", "scenes_with_prev", "filtered_scenes", "routes"}

    def shown(k: str, v: float) -> str:
        return str(int(v)) if k in counts else f"{v:.2f}" if k.endswith("_per_km") else f"{100 * v:.2f}"

    return "\n".join(f"{k:<{width}}  {shown(k, v)}" for k, v in rows)


# ---- the command line ------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", metavar="RUN_OR_CHECKPOINT", nargs="?", default=None,
                        help="a run folder (config.yaml + checkpoint.pt) or a checkpoint file; "
                             "leave out with --planner")
    parser.add_argument("overrides", nargs="*", default=[], metavar="KEY=VALUE",
                        help="set a data.* or eval.* key of the config it is scored under (with --planner "
                             "also planner.*, seed): eval.human_filter=false data.test_scenes=8")
    parser.add_argument("--planner", default=None, metavar="NAME",
                        help="evaluate a registered baseline planner instead (see `gfexp plugins --kind planner`)")
    parser.add_argument("--split", default=None, help="split to score (default: the config's eval.split)")
    parser.add_argument("--postproc", default=None,
                        help="registered post-processor applied first ('none': none, whatever the config says)")
    parser.add_argument("--no-human-filter", action="store_true", help="honest EPDMS: no false-positive filter")
    parser.add_argument("--closed-loop", action="store_true",
                        help="drive the split's closed-loop routes (replan at 2 Hz from rendered sensors, LQR "
                             "tracking, reactive traffic) and score DS, SR and per-ability success")
    parser.add_argument("--routes", default=None, metavar="SET",
                        help="closed-loop route set with --closed-loop: ci (9, default), default (45), full "
                             "(220), easy (3 free-driving)")
    parser.add_argument("--config", default=None,
                        help="experiment YAML (default: config.yaml beside the checkpoint); with --planner "
                             "an experiment or sweep YAML whose data, eval and planner params are used "
                             "(default: the default experiment config)")
    parser.add_argument("--out", default=None, help="records folder: the evaluation goes to OUT/<key>/ (default: "
                                                     "RUN/eval/<key>/; baselines: the output folder, default "
                                                     "results/baselines/<planner>-<split>-<dataset id>)")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if available)")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")


def resolve_target(target: str, config: str | None):
    """(experiment config, checkpoint path, run folder) of a run folder or a checkpoint file."""
    from gfexp.config import load_experiment

    path = Path(target)
    if path.is_dir():
        ckpt, run_dir = path / CHECKPOINT, path
    elif path.is_file():
        ckpt, run_dir = path, path.parent
    else:
        raise UserError("no such run folder or checkpoint", file=str(path))
    if not ckpt.is_file():
        raise UserError(f"the run folder has no {CHECKPOINT} (train it first)", file=str(path))
    cfg_file = Path(config) if config else run_dir / CONFIG
    if not cfg_file.is_file():
        raise UserError(f"no {CONFIG} beside the checkpoint; pass --config", file=str(cfg_file))
    return load_experiment(cfg_file), ckpt, run_dir


# What an evaluation's overrides may set: what it is scored on and how. A checkpoint fixes the model
# and its training (other model keys would not fit the weights); a baseline planner also takes its
# params and the seed it is fitted with.
EVAL_OVERRIDES = ("data", "eval")
PLANNER_OVERRIDES = ("data", "eval", "planner", "seed")
EVAL_CONFIG = "eval_config.yaml"


def main(args: argparse.Namespace) -> int:
    from gfexp.overrides import override_config

    args.target, args.overrides = split_target(args.target, args.overrides)
    check_closed_loop_flags(args)
    if args.planner is not None:
        return _main_planner(args)
    if args.target is None:
        raise UserError("name what to evaluate: a run folder or checkpoint, or --planner NAME",
                        key="RUN_OR_CHECKPOINT")
    if _is_baseline_run(Path(args.target)):
        return _main_baseline_run(args, Path(args.target))
    cfg, ckpt, run_dir = resolve_target(args.target, args.config)
    cfg = override_config(with_closed_loop(cfg, args), args.overrides, file=args.config or str(run_dir / CONFIG),
                          allowed=EVAL_OVERRIDES)
    metrics, where, existed = evaluate_record(
        cfg, ckpt, run_dir, records_root=args.out, split=args.split, postproc=args.postproc,
        human_filter=False if args.no_human_filter else None, device=args.device)
    if not existed:
        write_eval_config(where, cfg, args, args.split or cfg.eval.split)
    what = records.described(read_json(where / records.DEFINITION_JSON))
    _report(args, f"{ckpt} ({what})", metrics, where,
            note="an existing record, unchanged" if existed else "a new record")
    return 0


def _is_baseline_run(path: Path) -> bool:
    """A run folder of a baseline planner (`job: baseline_eval`): a config with a `planner:` block
    and no checkpoint."""
    from gfexp.config import read_yaml

    if not path.is_dir() or (path / CHECKPOINT).is_file() or not (path / CONFIG).is_file():
        return False
    raw = read_yaml(path / CONFIG)
    return isinstance(raw, dict) and bool(raw.get("planner"))


def _main_baseline_run(args: argparse.Namespace, run_dir: Path) -> int:
    """`gfexp eval RUN` of a baseline run: as for a checkpoint, the definition's record (the run's own
    evaluation as trained when it is that one, else `RUN/eval/<key>/`), never rewritten."""
    from gfexp.config import load_experiment
    from gfexp.eval.planners import evaluate_planner
    from gfexp.overrides import override_config

    file = args.config or str(run_dir / CONFIG)
    cfg = override_config(with_closed_loop(load_experiment(file), args), args.overrides, file=file,
                          allowed=EVAL_OVERRIDES)
    split = args.split or cfg.eval.split
    human_filter = False if args.no_human_filter else None
    eff = effective_config(cfg, split=split, postproc=args.postproc, human_filter=human_filter)
    defn = records.definition(_resolved(eff), checkpoint=None)

    def produce(out: Path) -> dict[str, float]:
        metrics = evaluate_planner(cfg, out, split=split, postproc=args.postproc, human_filter=human_filter)
        write_eval_config(out, cfg, args, split)
        return metrics

    metrics, where, existed = _record(run_dir, args.out, defn, produce)
    _report(args, f"planner {cfg.planner.name} of {run_dir} on {split}", metrics, where,
            note="an existing record, unchanged" if existed else "a new record")
    return 0


def check_closed_loop_flags(args: argparse.Namespace) -> None:
    """`--routes` names a known set and comes with `--closed-loop` (checked before any work)."""
    from gfexp.eval.closed_loop import ROUTE_SETS

    if args.routes is None:
        return
    if not args.closed_loop:
        raise UserError("--routes selects closed-loop routes: add --closed-loop", key="--routes",
                        value=args.routes)
    if args.routes not in ROUTE_SETS:
        raise UserError("unknown route set", key="--routes", value=args.routes, allowed=sorted(ROUTE_SETS))


def with_closed_loop(cfg, args: argparse.Namespace):
    """`cfg` with `eval.closed_loop` set when `--closed-loop` is given (its own block kept, the
    route set replaced by `--routes`), so the key=value overrides after it may refine it."""
    if not args.closed_loop:
        return cfg
    from gfexp.eval.config import ClosedLoopConfig

    block = cfg.eval.closed_loop or ClosedLoopConfig()
    if args.routes is not None:
        block = block.model_copy(update={"routes": args.routes})
    return cfg.model_copy(update={"eval": cfg.eval.model_copy(update={"closed_loop": block})})


def split_target(target: str | None, overrides: list[str]) -> tuple[str | None, list[str]]:
    """argparse fills the optional RUN_OR_CHECKPOINT first, so with --planner (or no target) the
    first KEY=VALUE lands there; an item with '=' that is no existing path is an override."""
    if target is not None and "=" in target and not Path(target).exists():
        return None, [target, *overrides]
    return target, overrides


def write_eval_config(out: Path, cfg, args: argparse.Namespace, split: str) -> None:
    """`eval_config.yaml` beside the metrics: the config they were scored under, command-line
    overrides and flags applied (the run's own config.yaml stays what it was trained with)."""
    import yaml

    from gfexp.config import resolved_dict

    tree = resolved_dict(cfg)
    tree["eval"].update(split=split, postproc=args.postproc if args.postproc is not None
                        else tree["eval"]["postproc"])
    if args.no_human_filter:
        tree["eval"]["human_filter"] = False
    head = f"# scored by: gfexp eval {' '.join(args.overrides)}".rstrip() + "\n"
    write_atomic(out / EVAL_CONFIG, head + yaml.safe_dump(tree, sort_keys=False))


def _main_planner(args: argparse.Namespace) -> int:
    from gfexp.eval.planners import (build_planner, default_out_dir, evaluate_planner, planner_block,
                                     planner_class)
    from gfexp.overrides import COMMAND_LINE, override_config

    if args.target is not None:
        raise UserError("give either RUN_OR_CHECKPOINT or --planner, not both", key="--planner",
                        value=args.planner)
    planner_class(args.planner, key="--planner")  # an unknown name fails before any data is made
    cfg, file = planner_config(args.config, args.planner)
    # the block overrides refine: this planner's own, with the config's params where it names it
    cfg = cfg.model_copy(update={"planner": planner_block(cfg, args.planner)})
    cfg = override_config(with_closed_loop(cfg, args), args.overrides, file=file, allowed=PLANNER_OVERRIDES,
                          check_components=False)
    if cfg.planner.name != args.planner:
        raise UserError("the planner is the one --planner names", file=COMMAND_LINE, key="planner.name",
                        value=cfg.planner.name, allowed=[args.planner])
    spec = cfg.planner
    if any(item.startswith("planner.") for item in args.overrides):  # bad params name the command line
        build_planner(spec, seed=cfg.seed, eval_cfg=cfg.eval, file=COMMAND_LINE)
    split = args.split or cfg.eval.split
    human_filter = False if args.no_human_filter else None

    def produce(out: Path) -> dict[str, float]:
        metrics = evaluate_planner(cfg, out, planner=spec, split=split, postproc=args.postproc,
                                   human_filter=human_filter, file=file)
        write_eval_config(out, cfg, args, split)
        return metrics

    if args.out:  # the folder the user named
        out, note = Path(args.out), None
        metrics = produce(out)
    else:  # an immutable record per evaluation definition, as for a run's checkpoint
        eff = effective_config(cfg, split=split, postproc=args.postproc, human_filter=human_filter)
        defn = records.definition({**_resolved(eff), "planner": spec.model_dump(mode="json")}, checkpoint=None)
        root = default_out_dir(cfg, spec, split)
        metrics, out, existed = _record(root, root, defn, produce)
        note = "an existing record, unchanged" if existed else "a new record"
    _report(args, f"planner {args.planner} on {split}", metrics, out, note=note)
    return 0


def planner_config(config: str | None, planner: str):
    """(experiment config, file) for `--planner`: the default config, an experiment YAML, or a sweep
    YAML (its run whose `planner.name` is `planner`, else its first run)."""
    from gfexp.config import ExperimentConfig, load_experiment, read_yaml
    from gfexp.sweep import load_sweep

    if config is None:
        return ExperimentConfig(), None
    raw = read_yaml(config)
    if _is_sweep(raw):
        runs = load_sweep(raw, file=config, check_components=False).runs
        run = next((r for r in runs if (r.config.get("planner") or {}).get("name") == planner), runs[0])
        return load_experiment(run.config, file=config, check_components=False), config
    if not isinstance(raw, (dict, type(None))):
        raise UserError("an experiment config must be a mapping", file=config, value=type(raw).__name__)
    return load_experiment(config, check_components=False), config  # a file: its `base:` chain too


def _is_sweep(raw) -> bool:
    """A sweep has a key no experiment config has; `base:` alone is both's (a config's base file)."""
    from gfexp.config import ExperimentConfig
    from gfexp.sweep import SweepSpec

    if not isinstance(raw, dict):
        return False
    sweep_only = set(SweepSpec.model_fields) - set(ExperimentConfig.model_fields)
    return bool((sweep_only - {"base"}) & set(raw)) or ("base" in raw and set(raw) <= set(SweepSpec.model_fields))


def _report(args: argparse.Namespace, what: str, metrics: dict, out: Path, *, note: str | None = None) -> None:
    if args.json:
        print(json.dumps(metrics, sort_keys=True))
        return
    n, unit = (metrics["routes"], "routes") if "routes" in metrics else (metrics["scenes"], "scenes")
    print(f"{what} ({int(n)} {unit}); results in {out}" + (f" ({note})" if note else ""))
    print(summary(metrics))

"""Evaluation records: each evaluation of a run is its own folder, keyed by what defines it, and
never rewritten.

    runs/<id>/
      metrics.json  scenes.csv  eval.json       the run's own evaluation as trained (written once by
                                                the runner; metrics.json adds the planner's figures:
                                                params_m, flops_g, macs_g, latency_*)
      eval/<key>/
        eval.json                               the definition (below) and its key
        metrics.json  scenes.csv                that evaluation's results

The definition is everything an evaluation's numbers depend on: the weights (sha256 of the
checkpoint file) or, for a baseline planner, its `planner:` block and seed; the model block (how the
weights are read); the data block (which scenes); the effective `eval:` block (split,
post-processor and its params, human filter, scorer and reference thresholds, METRIC entries);
`EVAL_VERSION`; and the scorer's code version `SCORER_VERSION` (gfexp.eval.config), so a scorer
fix gives every run a new record beside its old one instead of mixing two scorers in one table. Its key is the first 16 hex digits of the sha256 of its canonical JSON. A record is
written into a hidden staging folder and renamed into place in one step, so `eval/<key>/` is
complete or absent; an existing record is returned as it is, never recomputed over.

A table shows only evaluations under today's definition: a run whose own evaluation was made by an
older scorer (or before runs recorded their definition: no `eval.json` at the root, but a
checkpoint or a baseline planner to evaluate again) keeps its files, and `gfexp run SWEEP`
evaluates it once more into `eval/<key>/` (`stale_evaluations`; nothing retrains), so one table
never mixes two scorers. A run with neither definition nor checkpoint shows its root metrics. This module is torch-free (tables and the significance
bootstrap read it).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from gfexp.eval.config import SCORER_VERSION
from gfexp.io import file_sha256, read_json
from gfexp.store import metrics_problem

# Bump when the numbers of an unchanged definition change (scorer, tracker or post-processor code),
# so old records are no longer found under the new definitions' keys.
EVAL_VERSION = "evals-1"
EVAL_DIR = "eval"
DEFINITION_JSON = "eval.json"
METRICS_JSON = "metrics.json"
SCENES_CSV = "scenes.csv"
KEY_LENGTH = 16
# Figures of the planner itself, not of an evaluation: a row of another evaluation of the same run
# shows the run's own (they do not depend on split, post-processor or scorer).
PLANNER_FIGURES = ("params_m", "flops_g", "macs_g")
PLANNER_FIGURE_PREFIXES = ("latency_",)
# Keys of a resolved config that cannot change an evaluation's numbers.
NOT_DEFINING = (("data", "root"), ("data", "num_workers"), ("eval", "batch_size"))


# ---- definitions and keys ------------------------------------------------------------------------


def with_eval(resolved: dict, *, split: str | None = None, postproc: Any = None,
              human_filter: bool | None = None) -> dict:
    """A copy of a resolved config whose `eval:` block has the given overrides (None: unchanged;
    postproc 'none' removes the config's post-processor)."""
    out = copy.deepcopy(resolved)
    ev = out["eval"]
    if split is not None:
        ev["split"] = split
    if postproc is not None:
        ev["postproc"] = None if postproc == "none" else postproc
    if human_filter is not None:
        ev["human_filter"] = human_filter
    return out


def definition(resolved: dict, *, checkpoint: str | None) -> dict:
    """What defines the evaluation of a resolved config: see the module docstring.

    Args:
        resolved: the resolved config (`gfexp.config.resolved_dict`) with the effective eval block.
        checkpoint: sha256 of the checkpoint file; None for a baseline planner (its `planner:`
            block and seed define it).
    """
    cfg = copy.deepcopy(resolved)
    for block, key in NOT_DEFINING:
        cfg.get(block, {}).pop(key, None)
    ev = cfg["eval"]
    # `eval.human_filter` is the one the scorer uses (gfexp.eval.commands.score_rows)
    ev["scorer"] = {**ev["scorer"], "human_filter": ev["human_filter"]}
    out = {"version": EVAL_VERSION, "scorer_version": SCORER_VERSION, "data": cfg["data"], "eval": ev}
    if checkpoint is not None:
        out.update(checkpoint=checkpoint, model=cfg["model"])
    else:
        out.update(planner=cfg.get("planner"), seed=cfg.get("seed"))
    return out


def record_key(defn: dict) -> str:
    text = json.dumps(defn, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]


def file_digest(path: str | Path) -> str:
    """sha256 of a file, read in 1 MiB blocks (a paper-preset checkpoint is ~200 MB)."""
    return file_sha256(path)


def described(defn: dict) -> str:
    """One line saying what an evaluation applied: split, post-processor, human filter."""
    ev = defn["eval"]
    post = ev.get("postproc")
    post = "none" if post is None else post if isinstance(post, str) else \
        post["name"] + (f" {json.dumps(post['params'], sort_keys=True)}" if post.get("params") else "")
    if ev.get("closed_loop"):
        return f"closed loop, routes {ev['closed_loop']['routes']} of split {ev['split']}, postproc {post}"
    return f"split {ev['split']}, postproc {post}, human filter {'on' if ev['human_filter'] else 'off'}"


# ---- finding and writing records -------------------------------------------------------------------


def as_trained(run_dir: str | Path) -> dict | None:
    """The root `eval.json` of a run (its own evaluation's definition), None in older stores."""
    return read_json(Path(run_dir) / DEFINITION_JSON)


def find(run_dir: str | Path, key: str, records_root: str | Path | None = None) -> Path | None:
    """The folder holding the evaluation `key` of a run: the run folder itself when it is the run's
    own evaluation as trained, else `records_root/<key>` (default `run_dir/eval`) once complete."""
    own = as_trained(run_dir)
    if own is not None and own.get("key") == key and (Path(run_dir) / METRICS_JSON).is_file():
        return Path(run_dir)
    rec = Path(records_root or Path(run_dir) / EVAL_DIR) / key
    return rec if (rec / METRICS_JSON).is_file() else None


@contextmanager
def staging(records_root: str | Path, key: str) -> Iterator[Path]:
    """A hidden folder beside the final record to write it into; on leaving, it is renamed to
    `records_root/<key>` in one step, or dropped if that record appeared meanwhile (another process
    evaluated the same definition: its record stands) or the body raised."""
    root = Path(records_root)
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".staging-{key}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        yield tmp
        try:
            os.rename(tmp, root / key)  # fails when the target exists and is not empty
        except OSError:
            if not (root / key / METRICS_JSON).is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_definition(out_dir: str | Path, defn: dict) -> None:
    from gfexp.io import write_json

    write_json(Path(out_dir) / DEFINITION_JSON, {**defn, "key": record_key(defn)})


# ---- what a table reads ------------------------------------------------------------------------------


def checkpoint_digest(run_dir: str | Path) -> str | None:
    """sha256 of a run's checkpoint: the one its own evaluation recorded, else hashed now (older
    stores); None without a checkpoint."""
    own = as_trained(run_dir)
    if own is not None and own.get("checkpoint"):
        return own["checkpoint"]
    path = Path(run_dir) / "checkpoint.pt"
    return file_digest(path) if path.is_file() else None


def evaluation_key(run_dir: str | Path, resolved: dict) -> str:
    """The key of evaluating a run (its folder) under a resolved config (its effective eval block)."""
    digest = None if "planner" in resolved else checkpoint_digest(run_dir)
    return record_key(definition(resolved, checkpoint=digest))


def shown_evaluation(run) -> dict:
    """The resolved `eval:` block a table row shows: its `evals:` level, else the run's own."""
    evaluation = getattr(run, "evaluation", None)
    return run.config["eval"] if evaluation is None else evaluation


def evaluation_dir(store, run) -> Path | None:
    """Where the evaluation a table row shows lives under today's definition (scorer version
    included): the run folder when that is its own evaluation as trained, else its record under
    `eval/`; None if not recorded (yet): a run evaluated by an older scorer, or trained before runs
    recorded their definition, is evaluated again by `gfexp run` (`stale_evaluations`)."""
    run_dir = store.run_dir(run.id)
    if getattr(run, "evaluation", None) is None and as_trained(run_dir) is None and not reevaluable(run_dir, run):
        return run_dir  # a job that records no definition and cannot be evaluated again (test jobs)
    return find(run_dir, evaluation_key(run_dir, {**run.config, "eval": shown_evaluation(run)}))


def reevaluable(run_dir: Path, run) -> bool:
    """Whether a run can be evaluated again: it left a checkpoint, or it is a baseline planner's."""
    return (Path(run_dir) / "checkpoint.pt").is_file() or bool(run.config.get("planner"))


def stale_evaluations(sweep, store) -> list:
    """The (run, evaluation) pairs of a sweep whose run is done but whose evaluation is not recorded
    under today's definition: what `gfexp run` records after training (nothing retrains)."""
    return [r for r in sweep.evaluated if store.run_dir(r.id).is_dir() and store.state(r.id) == "done"
            and evaluation_dir(store, r) is None]


def run_metrics(store, run) -> dict:
    """The metrics a table shows for a finished run: its evaluation's, plus the planner figures
    (parameters, FLOPs, latency) of the run's own metrics or, where those lack the inference cost,
    of its cost record; {} when it is not finished, that evaluation is not recorded, or either is
    damaged (`damage` says how)."""
    if not store.run_dir(run.id).is_dir() or store.state(run.id) != "done":
        return {}
    own = store.metrics(run.id) or {}
    where = evaluation_dir(store, run)
    if where is None:
        return {}
    figures = {**cost_figures(store, run, own), **{k: v for k, v in own.items() if is_planner_figure(k)}}
    record = own if where == store.run_dir(run.id) else read_json(where / METRICS_JSON)
    return {**figures, **record} if metrics_problem(record) is None else {}


def damage(store, run) -> list[str]:
    """What is damaged in the folders a table row reads for `run` (gfexp.store.Store.problems, and
    the metrics of the evaluation record it shows); [] for a run not made yet."""
    if not store.run_dir(run.id).is_dir():
        return []
    out = store.problems(run.id)
    if out or store.state(run.id) != "done":
        return out
    where = evaluation_dir(store, run)
    bad = None if where is None else metrics_problem(read_json(where / METRICS_JSON))
    return [] if bad is None else [f"{where.relative_to(store.run_dir(run.id))}/{bad}"]


def scenes_path(store, run) -> Path | None:
    where = evaluation_dir(store, run)
    return None if where is None else where / SCENES_CSV


def is_planner_figure(name: str) -> bool:
    return name in PLANNER_FIGURES or name.startswith(PLANNER_FIGURE_PREFIXES)


# ---- inference-cost records --------------------------------------------------------------------------


def is_cost_figure(name: str) -> bool:
    """A figure of the inference cost (gfexp.eval.cost.inference_cost): FLOPs, MACs, latency."""
    return is_planner_figure(name) and name != "params_m"


def cost_definition(resolved: dict) -> dict:
    """What defines a run's inference cost: its model block at its preset (shapes, not weights),
    and `EVAL_VERSION`. The machine is not part of it: the record says where it was timed."""
    return {"version": EVAL_VERSION, "kind": "inference_cost", "model": resolved["model"],
            "preset": resolved["data"]["preset"]}


def cost_record_dir(store, run) -> Path | None:
    """The folder of a run's cost record (`eval/<key>/`), None until `gfexp run` measured it."""
    return find(store.run_dir(run.id), record_key(cost_definition(run.config)))


def recorded_cost(store, run) -> dict:
    """The figures of a run's cost record ({} when there is none, or it is damaged)."""
    where = cost_record_dir(store, run)
    if where is None:
        return {}
    record = read_json(where / METRICS_JSON)
    return record if metrics_problem(record) is None else {}


def cost_figures(store, run, own: dict) -> dict:
    """A run's inference cost: the figures of its own metrics `own` (job train_eval_cost), else its
    cost record's (read only then); {} when it has neither."""
    return {k: v for k, v in own.items() if is_cost_figure(k)} or recorded_cost(store, run)


def missing_costs(sweep, store) -> list:
    """The finished runs of a sweep whose table shows cost figures (`table.extras`) that neither the
    run's own metrics (job train_eval_cost) nor a cost record has: what `gfexp run` measures after
    training (`gfexp.eval.commands.record_costs`). Baseline planners have no model to measure."""
    table = sweep.spec.table
    if table is None or not any(is_cost_figure(name) for name in table.extras):
        return []
    return [run for run in sweep.runs  # unique by id (gfexp.sweep checks)
            if not run.config.get("planner") and store.run_dir(run.id).is_dir() and store.state(run.id) == "done"
            and not cost_figures(store, run, store.metrics(run.id) or {})]

"""The report's sections that run a model: failure mining (paper Figure 6) and the Gaussians after
every encoder block (paper Figure 3).

Failure mining reads the chosen run's per-scene scores (the `scenes.csv` of the evaluation its row
shows), takes the worst scenes per sub-metric, and plans them again with the run's checkpoint,
through the evaluation's own `predict` (its post-processor included), so the plan drawn is the
plan scored. The scene is drawn from its scene record (`gfexp.viz.scene`), the expert from the
sample's target. The Gaussians are `gfexp.viz.model.model_view`'s, of the split's first scene.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from gfexp.errors import UserError
from gfexp.report import figures as F
from gfexp.report.labels import metric_label
from gfexp.report.page import (Cells, Report, best_run, has_checkpoint, read_scene_rows, run_scenes,
                               worst_scenes)
from gfexp.store import Store
from gfexp.sweep import Run


@dataclass
class Loaded:
    """A run's planner on the split of the evaluation its row shows."""

    run: Run
    cfg: object  # ExperimentConfig with that evaluation's eval block
    dataset: object  # SampleDataset of cfg.eval.split
    planner: object
    postproc: object
    device: object

    def sample(self, token: str):
        return self.dataset[self.dataset.index_of(token)]

    def plans(self, tokens: list[str]) -> dict[str, np.ndarray]:
        """token -> [8, 3] plan, as `gfexp eval` makes it (post-processor applied)."""
        from gfexp.eval.commands import predict

        samples = [self.sample(t) for t in tokens]
        plans, _ = predict(self.planner, samples, batch_size=self.cfg.eval.batch_size,
                           postproc=self.postproc, miou=False, device=self.device)
        return dict(zip(tokens, plans))


class Models:
    """Planners loaded once per (run, evaluation): failure mining and the Gaussians may share one."""

    def __init__(self, store: Store, *, device: str | None, log):
        self.store, self.device, self.log = store, device, log
        self._cache: dict[tuple[str, str], Loaded] = {}

    def get(self, run: Run) -> Loaded:
        """Raises UserError when the run's config or checkpoint does not load (the caller skips)."""
        key = (run.id, json.dumps(run.evaluation, sort_keys=True))
        if key not in self._cache:
            self.log(f"report: loading run {run.id} ({run.label()})")
            self._cache[key] = self._load(run)
        return self._cache[key]

    def _load(self, run: Run) -> Loaded:
        import torch

        from gfexp.config import load_experiment
        from gfexp.data import open_split
        from gfexp.eval.commands import load_planner
        from gfexp.postproc.base import build_postproc

        resolved = run.config if run.evaluation is None else {**run.config, "eval": run.evaluation}
        cfg = load_experiment(resolved, file=str(self.store.run_dir(run.id) / "config.yaml"))
        dev = torch.device(self.device or ("cuda" if torch.cuda.is_available() else "cpu"))
        dataset = open_split(cfg.data, cfg.eval.split)
        planner = load_planner(cfg.model, self.store.run_dir(run.id) / "checkpoint.pt", dataset.preset, dev)
        return Loaded(run, cfg, dataset, planner, build_postproc(cfg.eval.postproc), dev)


# ---- failure mining ----------------------------------------------------------------------------


def failure_section(report: Report, store: Store, cells: Cells, chosen: Run | None, worst: int,
                    models: Models) -> Run | None:
    """The worst `worst` scenes per sub-metric of one run, as BEV panels and a table; returns the
    run drawn (None when nothing could be)."""
    report.heading("Failure mining")
    run, why = _mined_run(cells, store, chosen)
    if run is None:
        report.skip("failure mining", why)
        return None
    path = run_scenes(store, run)
    if path is None:
        report.skip("failure mining", f"run {run.id} has no scenes.csv for the evaluation its row shows")
        return None
    rows = read_scene_rows(path)
    picked = {m: worst_scenes(rows, m, worst) for m in F.SUBMETRICS}
    failing = {m: r for m, r in picked.items() if r}
    where = "its evaluation as trained" if path.parent == store.run_dir(run.id) else \
        f"its evaluation record `eval/{path.parent.name}`"
    report.text(f"Run `{run.id}` ({run.label()}), {why}: {len(rows)} scenes of {where}. Per sub-metric, "
                f"the {worst} lowest-scoring scenes below 1 (scores 0..1).")
    if not failing:
        report.text("No scene scores below 1 on any sub-metric.")
        return run
    try:
        loaded = models.get(run)
    except UserError as exc:
        report.skip("the failure scenes' plans", str(exc))
        return None
    tokens = list(dict.fromkeys(r["token"] for rs in failing.values() for r in rs))
    models.log(f"report: planning {len(tokens)} failure scene(s) with run {run.id}")
    plans = loaded.plans(tokens)
    grid = [[_case(loaded, plans, r, m) for r in rs] for m, rs in failing.items()]
    names = [_name(m) for m in failing]
    report.figure("failures", F.failures_figure(grid, names),
                  f"Worst test scenes per sub-metric of run {run.id}: its plan (red), the expert (green), "
                  "agents at t = 0 (vehicles blue, pedestrians red, static objects orange)")
    report.text(_failure_table(failing))
    perfect = [_name(m) for m, rs in picked.items() if not rs]
    if perfect:
        report.text(f"No scene below 1 on {', '.join(perfect)}.")
    return run


def _mined_run(cells: Cells, store: Store, chosen: Run | None) -> tuple[Run | None, str]:
    if chosen is not None:
        return chosen, "chosen with --run"
    best = best_run(cells, store)
    if best is None:
        return None, "no finished run with a checkpoint in this sweep (baseline planners have none)"
    key, run = best
    return run, f"the first seed of the best row by mean EPDMS ({Cells.label(key)})"


def _name(metric: str) -> str:
    return metric_label(metric).text


def _case(loaded: Loaded, plans: dict[str, np.ndarray], row: dict, metric: str) -> F.BevCase:
    from gfexp.viz.scene import ego_scene

    token = row["token"]
    _, targets = loaded.sample(token)
    title = (f"{token} ({row['scenario']})\n{_name(metric)} {float(row[metric]):.2f}, "
             f"EPDMS {float(row['epdms']):.2f}")
    return F.BevCase(ego_scene(loaded.dataset.record(token)), targets.trajectory.numpy(), plans[token], title)


def _failure_table(failing: dict[str, list[dict]]) -> str:
    lines = ["| sub-metric | rank | token | scenario | score | EPDMS |", "| :-- | --: | :-- | :-- | --: | --: |"]
    for m, rs in failing.items():
        lines += [f"| {_name(m)} | {k} | {r['token']} | {r['scenario']} | {float(r[m]):.2f} | "
                  f"{float(r['epdms']):.2f} |" for k, r in enumerate(rs, start=1)]
    return "\n".join(lines)


# ---- Gaussians ---------------------------------------------------------------------------------


def is_gaussian(run: Run) -> bool:
    """A trained run of the gaussian backend (a baseline's config has a default model block too)."""
    return run.config.get("job") != "baseline_eval" and run.config["model"]["fusion"]["name"] == "gaussian"


def gaussian_section(report: Report, store: Store, cells: Cells, mined: Run | None, models: Models) -> None:
    report.heading("Gaussians after every encoder block")
    keys = [k for k in cells.keys if any(is_gaussian(r) for r in cells.members[k])]
    if not keys:
        report.skip("the Gaussians", "no run of this sweep uses the gaussian fusion backend")
        return
    if mined is not None and is_gaussian(mined) and has_checkpoint(store, mined):
        run = mined
    else:
        best = best_run(cells, store, keys)
        run = None if best is None else best[1]
    if run is None:
        report.skip("the Gaussians", "no gaussian run is finished with a checkpoint yet")
        return
    try:
        loaded = models.get(run)
    except UserError as exc:
        report.skip("the Gaussians", str(exc))
        return
    from gfexp.viz.model import model_view

    token = loaded.dataset.tokens[0]
    models.log(f"report: Gaussians of run {run.id} on {token}")
    feats, targets = loaded.sample(token)
    blocks = model_view(loaded.planner, feats).gaussians
    titles = ["initialisation"] + [f"after block {b}" for b in range(1, len(blocks))]
    report.text(f"Run `{run.id}` ({run.label()}), scene `{token}` (the first of its "
                f"{loaded.cfg.eval.split} split), over its semantic BEV target.")
    report.figure("gaussians", F.gaussians_figure(targets.bev_semantic.numpy(), blocks, titles),
                  "Gaussians before the first and after every encoder block: 1-sigma ellipses coloured "
                  "by their most likely class, alpha by opacity")

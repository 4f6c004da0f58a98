"""The baseline planner interface: a planner that is not a trained `models.Planner` checkpoint.

    planner = build_planner(Component(name="constant_velocity", params={"process_noise": 0.5}))
    planner.fit(train_dataset)                    # no-op unless the planner learns (ego_mlp)
    plans = planner.plan(features, records)       # [B, 8, 3] float64, current ego frame

Planners are PLANNER registry entries. gfexp itself defines none: the five reference baselines
(standstill, constant_velocity, ego_mlp, pdm_closed, expert) ship in the `gfexp_baselines`
package (`baselines/gfexp_baselines/`), registered by entry points in the group `gfexp.planner`
exactly as a third-party plugin would be. `gfexp eval --planner NAME` and the `baseline_eval` job
(`job: baseline_eval` with a `planner: {name, params}` block) both go through `evaluate_planner`,
which plans a split and hands the plans to `gfexp.eval.commands.score_plans`, the same scoring
and writing path as a checkpoint's evaluation.

What a planner sees is declared on its class, so a table can say which rows are privileged:

    uses_records = False   plan() gets records=None: the batched `Features` only (status, sensors)
    uses_records = True    plan() also gets the scene records, in batch order
    privileged   = True    ... and reads what a deployed planner cannot: the logged future of the
                           agents or of the expert (PDM-Closed, expert replay)
    learns       = True    fit(train_dataset) is called before planning (ego_mlp)

A planner that reads records but is not privileged promises to use only the past: `ego_history`
is the accessor for that (NAVSIM's agent input carries the same ego poses).
"""

from __future__ import annotations

from typing import Any, ClassVar, Sequence

import numpy as np

from gfexp.configbase import Component, Strict, parse_block
from gfexp.data.contract import NUM_FUTURE_POSES, POSE_DIM
from gfexp.errors import RunFailure, UserError
from gfexp.registry import PLANNER
from gfexp.data.records import CURRENT_INDEX, STEPS_PER_POSE, SceneRecord, poses_world_to_ego

PLAN_SHAPE = (NUM_FUTURE_POSES, POSE_DIM)  # 8 poses (x, y, heading) at 0.5 s, current ego frame


class NoParams(Strict):
    """A planner without knobs: any key is an error."""


class BasePlanner:
    """Plans a batch of scenes. Subclasses set `Params` (a pydantic `Strict` model whose fields are
    the keys `planner.params.<field>`) and the class flags above, and implement `plan`."""

    Params: ClassVar[type[Strict]] = NoParams
    uses_records: ClassVar[bool] = False
    privileged: ClassVar[bool] = False
    learns: ClassVar[bool] = False

    def __init__(self, params: Strict | None = None, *, seed: int = 0, eval_cfg=None):
        """
        Args:
            params: an instance of `Params` (default: its defaults).
            seed: the run's seed (learned planners seed their weights and shuffling with it).
            eval_cfg: the experiment's `EvalConfig` (a planner that scores, PDM-Closed, scores
                with the same thresholds as the evaluation); default the default EvalConfig.
        """
        from gfexp.eval.config import EvalConfig

        self.params = params if params is not None else self.Params()
        self.seed = seed
        self.eval_cfg = eval_cfg if eval_cfg is not None else EvalConfig()

    @classmethod
    def from_config(cls, params: dict[str, Any] | None, *, seed: int = 0, eval_cfg=None,
                    key: str = "planner.params", file: str | None = None) -> "BasePlanner":
        return cls(parse_block(cls.Params, params, key=key, file=file), seed=seed, eval_cfg=eval_cfg)

    def fit(self, train_dataset) -> None:
        """Learn from a `SampleDataset` (the train split). Default: nothing to learn."""

    def plan(self, features, records: Sequence[SceneRecord] | None) -> np.ndarray:
        """Plans [B, 8, 3] (x, y, heading) at 0.5 s over 4 s, in each scene's current ego frame.

        Args:
            features: batched `Features` (B = len(features.token)).
            records: the B scene records when `uses_records`, else None.
        """
        raise NotImplementedError

    def num_parameters(self) -> int:
        """Learned parameters (0 for a rule-based planner); shown as `params_m` in tables."""
        return 0


# ---- helpers for planners -----------------------------------------------------------------------


def ego_history(record: SceneRecord, step: int = STEPS_PER_POSE) -> np.ndarray:
    """The ego's past poses up to now [K, 3] (x, y, heading), oldest first, in the current ego frame.

    The log holds 1.5 s of history at 10 Hz (`CURRENT_INDEX` = 15 steps); `step` = 5 gives
    NAVSIM's four 2 Hz history frames at t = -1.5, -1.0, -0.5, 0 s, step = 1 every 0.1 s step.
    The last row is the current pose, (0, 0, 0). Nothing after t = 0 is read.
    """
    if step < 1:
        raise UserError("history step must be at least 1", key="step", value=step)
    idx = np.arange(CURRENT_INDEX % step, CURRENT_INDEX + 1, step)
    return poses_world_to_ego(record.ego_log[idx, :3], record.ego_pose)


def batch_size_of(features) -> int:
    return len(features.token) if isinstance(features.token, (list, tuple)) else 1


# ---- building and running -------------------------------------------------------------------------


def planner_class(name: str, *, key: str = "planner.name", file: str | None = None) -> type[BasePlanner]:
    """The PLANNER entry `name`; an unknown name is a UserError listing the registered planners."""
    return PLANNER.get(name, key=key, file=file)


def build_planner(spec: Component, *, seed: int = 0, eval_cfg=None, file: str | None = None,
                  key: str = "planner") -> BasePlanner:
    """The planner of a `{name, params}` block, its params validated (errors name `planner.params.<k>`)."""
    cls = planner_class(spec.name, key=f"{key}.name", file=file)
    return cls.from_config(spec.params, seed=seed, eval_cfg=eval_cfg, key=f"{key}.params", file=file)


def check_plans(plans, batch: int, name: str) -> np.ndarray:
    """A planner's output as float64 [B, 8, 3], else a RunFailure naming the planner."""
    a = np.asarray(plans, dtype=np.float64)
    if a.shape != (batch, *PLAN_SHAPE):
        raise RunFailure(f"planner '{name}' returned plans of shape {a.shape}, expected {(batch, *PLAN_SHAPE)}")
    return a


def plan_split(planner: BasePlanner, dataset, *, batch_size: int = 8, postproc=None,
               name: str | None = None) -> np.ndarray:
    """Plans [S, 8, 3] for every sample of a `SampleDataset`, in token order."""
    import torch

    from gfexp.eval.commands import batches

    name = name or type(planner).__name__
    plans = []
    for feats, _ in batches(dataset, batch_size, desc=f"planning ({name})"):
        records = [dataset.record(t) for t in feats.token] if planner.uses_records else None
        plan = check_plans(planner.plan(feats, records), len(feats.token), name)
        if postproc is not None:
            plan = postproc(torch.from_numpy(plan).float(), feats.status).detach().double().cpu().numpy()
        plans.append(plan)
    return np.concatenate(plans) if plans else np.zeros((0, *PLAN_SHAPE))


def evaluate_planner(exp_cfg, out_dir, *, planner: Component | None = None, split: str | None = None,
                     postproc=None, human_filter: bool | None = None,
                     file: str | None = None) -> dict[str, float]:
    """Fit (if it learns), plan and score a baseline planner on one split; write the results.

    Args:
        exp_cfg: the `ExperimentConfig`: its data block picks the dataset (the train split for
            fitting, `split` for scoring), its eval block the scorer; its seed seeds the planner.
        planner: the `{name, params}` block; default `exp_cfg.planner`.
        split, postproc, human_filter: override the eval block (as `gfexp.eval.commands.evaluate`).
    Returns:
        The flat metrics written to `out_dir/metrics.json` (plus `params_m`), as `evaluate`.
    """
    from gfexp.data import open_split
    from gfexp.eval import records
    from gfexp.eval.commands import _resolved, effective_config, score_plans
    from gfexp.postproc.base import build_postproc

    spec = planner if planner is not None else exp_cfg.planner
    if spec is None:
        raise UserError("no planner named: give --planner or a `planner: {name, params}` block",
                        file=file, key="planner", allowed=PLANNER.names())
    cfg = effective_config(exp_cfg, split=split, postproc=postproc, human_filter=human_filter)
    ecfg = cfg.eval
    model = build_planner(spec, seed=cfg.seed, eval_cfg=ecfg, file=file)
    post = build_postproc(ecfg.postproc)
    if model.learns:
        model.fit(open_split(cfg.data, "train"))
    defn = records.definition({**_resolved(cfg), "planner": spec.model_dump(mode="json")}, checkpoint=None)
    if ecfg.closed_loop is not None:  # drive the routes instead of planning the split's scenes
        from gfexp.eval.closed_loop import baseline_driver, run_closed_loop

        return run_closed_loop(cfg, baseline_driver(model, spec.name, post), out_dir, definition=defn,
                               extra={"params_m": model.num_parameters() / 1e6})
    dataset = open_split(cfg.data, ecfg.split)
    plans = plan_split(model, dataset, batch_size=ecfg.batch_size, postproc=post, name=spec.name)
    return score_plans(cfg, dataset, plans, out_dir, definition=defn,
                       extra={"params_m": model.num_parameters() / 1e6})


def planner_block(exp_cfg, name: str) -> Component:
    """The `{name, params}` block for planner `name`: the config's own `planner:` block when it names
    the same planner (its params apply), else `name` with default params."""
    own = getattr(exp_cfg, "planner", None)
    return own if own is not None and own.name == name else Component(name=name)


def default_out_dir(exp_cfg, spec: Component, split: str, root: str = "results/baselines"):
    """`results/baselines/<planner>-<split>-<dataset id>[-<params hash>]/`: one folder per planner,
    split and dataset (the dataset id is its source's `dataset_id`: for the synthetic world the
    content hash of its generator config and code), holding
    one record per evaluation definition (`<key>/`, as a run's `eval/<key>/`), never rewritten."""
    import hashlib
    import json
    from pathlib import Path

    from gfexp.data import source_of

    name = f"{spec.name}-{split}-{source_of(exp_cfg.data).dataset_id(exp_cfg.data, split)}"
    if spec.params:
        name += "-" + hashlib.sha256(json.dumps(spec.params, sort_keys=True).encode()).hexdigest()[:8]
    return Path(root) / name

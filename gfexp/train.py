"""Training: the loop and checkpoints with exact resume (`gfexp train` is gfexp/train_command.py).

    result = train(cfg.model, cfg.train, cfg.data, Path("results/runs/x"))   # or an in-memory Dataset

The loop follows DiffusionDrive's recipe (docs/reference.md §1.6), which GaussianFusion matches: AdamW,
lr 6e-4 (image backbone x 0.5), weight decay 1e-4, linear warm-up then cosine to min_lr, stepped per
iteration. AMP (autocast) runs on CUDA only. Every `checkpoint_every` epochs the model, optimizer,
schedule, RNG states, epoch, step and loss history are written atomically to `checkpoint.pt` (and
copied to `last_good.pt`), their sha256 in `checksums.json`, checked on every load; a run started
again in the same folder resumes from it (from `last_good.pt` when it is damaged) and ends with the
same weights as an uninterrupted run (on CPU), because the data order of each epoch is a pure
function of (seed, epoch) and the RNG states are restored. A non-finite loss stops the run with a
`RunFailure` naming the step, before the bad update is applied, so the last checkpoint stays good.
All checkpoint entries are tensors or plain types: `torch.load(path, weights_only=True)` reads them.
Curves (every loss term, lr, grad norm, samples/s per step; epoch means and validation terms per
epoch) go through one `gfexp.tracking.Trackers` to `scalars.csv` and the trackers `train.trackers`
names; a resumed run's curves equal an uninterrupted one's, samples/s aside.
"""

from __future__ import annotations

import json
import math
import pickle
import random
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from gfexp import checksums
from gfexp.data.config import DataConfig
from gfexp.data.contract import Preset, collate
from gfexp.errors import RunFailure, UserError
from gfexp.io import atomic_file, copy_atomic
from gfexp.models.config import PlannerConfig
from gfexp.models.planner import Planner, build_planner
from gfexp.progress import progress
from gfexp.registry import HEAD
from gfexp.tracking import TRAIN_LOG, Trackers, open_trackers
from gfexp.train_config import TrainConfig

CHECKPOINT = "checkpoint.pt"
LAST_GOOD = "last_good.pt"
LOG = TRAIN_LOG  # "train_log.jsonl"
STEP_ONLY = ("lr", "grad_norm", "samples_per_s")  # per-step scalars that are not loss terms


@dataclass
class TrainResult:
    run_dir: Path
    checkpoint: Path
    epochs_done: int
    steps: int
    history: list[dict[str, float]] = field(default_factory=list)  # per epoch: mean of every loss term

    @property
    def final_loss(self) -> float:
        return self.history[-1]["total"] if self.history else math.nan


class WarmupCosine:
    """Per-step learning rate: linear warm-up to `lr`, then cosine to `min_lr` (DD's WarmupCosLR).

    Each param group carries `lr_mult`; its lr is the schedule times that multiplier.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, *, lr: float, min_lr: float, warmup_steps: int,
                 total_steps: int, restart_steps: int = 0):
        self.optimizer, self.lr, self.min_lr = optimizer, lr, min_lr
        self.warmup_steps, self.total_steps = warmup_steps, max(total_steps, 1)
        self.restart_steps = restart_steps  # then a second cosine from lr (train.head_epochs)
        self.step_count = 0
        self._apply()

    def lr_at(self, step: int) -> float:
        if step < self.warmup_steps:
            return self.lr * (step + 1) / self.warmup_steps
        if self.restart_steps and step >= self.total_steps:
            return self._cosine((step - self.total_steps) / self.restart_steps)
        return self._cosine((step - self.warmup_steps) / max(self.total_steps - self.warmup_steps, 1))

    def _cosine(self, progress_: float) -> float:
        return self.min_lr + (self.lr - self.min_lr) * 0.5 * (1 + math.cos(math.pi * min(progress_, 1.0)))

    def _apply(self) -> None:
        lr = self.lr_at(self.step_count)
        for group in self.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_mult", 1.0)

    def step(self) -> None:
        self.step_count += 1
        self._apply()

    def state_dict(self) -> dict:
        return {"step_count": self.step_count}

    def load_state_dict(self, state: dict) -> None:
        self.step_count = int(state["step_count"])
        self._apply()


# ---- seeding and RNG state -------------------------------------------------------------------


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """All RNG states as tensors and plain types (loadable with weights_only=True)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "python": random.getstate(),
        "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached": float(cached)},
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached"]))


# ---- checkpoints -----------------------------------------------------------------------------


def save_checkpoint(run_dir: Path, payload: dict) -> Path:
    """Write `checkpoint.pt` atomically and record its sha256 (gfexp.checksums), then write
    `last_good.pt` as a real copy of it (a hard link would share any damage). A failed write (disk
    full, a file size limit) leaves the previous files and no temporary file."""
    path, last_good = run_dir / CHECKPOINT, run_dir / LAST_GOOD
    try:
        with atomic_file(path) as f:
            torch.save(payload, f)
        digest = checksums.record(path)
        copy_atomic(path, last_good)
        checksums.record(last_good, digest)
    except (OSError, RuntimeError) as exc:  # torch reports a short write as "unexpected pos"
        raise RunFailure(f"could not write the checkpoint {path} (disk full or a file size limit?): "
                         f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read a training checkpoint with `weights_only=True` (no arbitrary pickles), after checking it
    against the sha256 recorded when it was written (where one was: gfexp.checksums)."""
    path = Path(path)
    if not path.is_file():
        raise UserError("checkpoint not found", file=str(path))
    damage = checksums.problem(path)
    if damage is not None:
        raise UserError(f"damaged checkpoint: {damage}", file=str(path))
    if not zipfile.is_zipfile(path):  # torch.save writes a zip; anything else is damage, not a format
        raise UserError("not a readable checkpoint (not a torch zip archive: damaged or truncated)",
                        file=str(path))
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError:
        # torch's own message suggests weights_only=False, i.e. running whatever the file says
        raise UserError("refused: the file holds objects other than tensors and plain types, which a "
                        "gfexp checkpoint never does (damaged, or not a gfexp checkpoint); it was not "
                        "loaded", file=str(path)) from None
    except (RuntimeError, EOFError, ValueError, KeyError, IndexError) as exc:
        raise UserError(f"not a readable checkpoint (damaged or truncated): {type(exc).__name__}",
                        file=str(path)) from None


def resume_state(run_dir: Path, device) -> dict | None:
    """The checkpoint to resume from: `checkpoint.pt`, else (missing or damaged) `last_good.pt`,
    which is then copied back over `checkpoint.pt` (what evaluation reads); None when neither is
    there. Damage is reported on stderr, then the next file is tried."""
    found = False
    for name in (CHECKPOINT, LAST_GOOD):
        path = run_dir / name
        if not path.is_file():
            continue
        found = True
        try:
            state = load_checkpoint(path, device)
        except UserError as exc:
            print(f"warning: {exc}", file=sys.stderr, flush=True)
            continue
        if name == LAST_GOOD:
            copy_atomic(path, run_dir / CHECKPOINT)
            checksums.record(run_dir / CHECKPOINT, checksums.recorded(run_dir)[LAST_GOOD]["sha256"])
        return state
    if found:
        raise UserError("no intact checkpoint to resume from; pass --no-resume (or delete them) to "
                        "train from the start", file=str(run_dir / CHECKPOINT))
    return None


def planner_from_checkpoint(path: str | Path, *, device: str | torch.device = "cpu") -> Planner:
    """Rebuild the trained Planner (eval mode) from a checkpoint: its config, preset and weights
    (the cascade anchors are a buffer of the weights, so no dataset is needed)."""
    ckpt = load_checkpoint(path, device)
    cfg = PlannerConfig(**ckpt["config"]["model"])
    anchors = ckpt["model"].get("head.anchors")
    model = build_planner(cfg, Preset.get(ckpt["config"]["preset"]), anchors=anchors)
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval()


# ---- data ------------------------------------------------------------------------------------


def resolve_data(data: Dataset | DataConfig, preset: Preset | None) -> tuple[Dataset, Preset]:
    """A train Dataset and its preset, from a DataConfig (its source's split, built on first use) or a Dataset."""
    if isinstance(data, DataConfig):
        from gfexp.data import open_split

        return open_split(data, "train"), Preset.get(data.preset)
    preset = preset or getattr(data, "preset", None)
    if preset is None:
        raise UserError("an in-memory dataset needs its preset", key="preset")
    return data, preset


def resolve_anchors(dataset: Dataset, anchors, k: int, *, key: str = "model.head.params.num_anchors") -> torch.Tensor:
    """The cascade anchors [k, 8, 2]: given, else the train split's stored K-means anchors
    (`gfexp.data.anchors`), else K-means of an in-memory dataset's trajectories."""
    if anchors is not None:
        return torch.as_tensor(np.asarray(anchors), dtype=torch.float32)
    if len(dataset) < k:
        raise UserError(f"the train split has {len(dataset)} samples, fewer than the anchors to cluster",
                        key=key, value=k, allowed=f"1..{len(dataset)}")
    from gfexp.data.anchors import kmeans_anchors, load_anchors
    from gfexp.data.dataset import SampleDataset

    if isinstance(dataset, SampleDataset):
        return torch.as_tensor(load_anchors(dataset.path, k), dtype=torch.float32)
    trajs = np.stack([dataset[i][1].trajectory[:, :2].numpy() for i in range(len(dataset))])
    return torch.as_tensor(kmeans_anchors(trajs, k), dtype=torch.float32)


def resolve_val(data, val_data) -> Dataset | None:
    """The validation split scored after every epoch: given, else the DataConfig's val split."""
    if val_data is not None or not isinstance(data, DataConfig):
        return val_data
    from gfexp.data import open_split

    return open_split(data, "val")


@torch.no_grad()
def validation_losses(model: Planner, dataset: Dataset, batch_size: int, device: torch.device) -> dict[str, float]:
    """Mean loss terms over a split, in eval mode with the map built (the curves' second line)."""
    from gfexp.eval.commands import batches

    model.eval()
    sums: dict[str, float] = {}
    n = 0
    for feats, targs in batches(dataset, batch_size, desc="validating"):
        feats, targs = feats.to(device), targs.to(device)
        terms = model.loss(model(feats, build_map=True), targs)
        b = len(targs.token)
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + float(v) * b
        n += b
    return {f"val_{k}": v / max(n, 1) for k, v in sums.items()}


def epoch_order(n: int, seed: int, epoch: int) -> list[int]:
    """The sample order of one epoch: a pure function of (seed, epoch), so resume replays it."""
    g = torch.Generator().manual_seed(seed * 100_003 + epoch)
    return torch.randperm(n, generator=g).tolist()


# ---- the loop --------------------------------------------------------------------------------


@dataclass
class _Loop:
    """Everything one training run mutates, so save/restore is one place."""

    model: Planner
    optimizer: torch.optim.Optimizer
    schedule: WarmupCosine
    scaler: torch.amp.GradScaler | None
    preset: str = "tiny"
    epoch: int = 0
    step: int = 0
    history: list[dict[str, float]] = field(default_factory=list)

    def state(self, model_cfg: PlannerConfig, train_cfg: TrainConfig) -> dict:
        return {
            "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
            "scheduler": self.schedule.state_dict(),
            "scaler": self.scaler.state_dict() if self.scaler is not None else {},
            "rng": rng_state(), "epoch": self.epoch, "step": self.step, "history": self.history,
            "config": {"model": model_cfg.model_dump(mode="json"), "train": train_cfg.model_dump(mode="json"),
                       "preset": self.preset},
        }

    def restore(self, ckpt: dict) -> None:
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.schedule.load_state_dict(ckpt["scheduler"])
        if self.scaler is not None and ckpt["scaler"]:
            self.scaler.load_state_dict(ckpt["scaler"])
        set_rng_state(ckpt["rng"])
        self.epoch, self.step, self.history = int(ckpt["epoch"]), int(ckpt["step"]), list(ckpt["history"])


def head_only(loop: _Loop, cfg: TrainConfig) -> bool:
    """Whether this epoch trains the planning head alone (the `train.head_epochs` after the joint ones)."""
    return loop.epoch >= cfg.epochs


def _head_step_losses(model: Planner, feats, targs) -> dict[str, torch.Tensor]:
    """The planning head's loss on the frozen rest's scene representation (no map or agents are
    predicted, so `Planner.loss` has only the head's terms to sum)."""
    with torch.no_grad():
        scene = model.fusion(feats, model.image_backbone, model.lidar_backbone)
    return model.loss(model.head(scene), targs)


def _train_step(loop: _Loop, feats, targs, cfg: TrainConfig, device: torch.device) -> dict[str, float]:
    feats, targs = feats.to(device), targs.to(device)
    amp = cfg.amp and device.type == "cuda"
    dtype = torch.bfloat16 if cfg.amp_dtype == "bfloat16" else torch.float16
    with torch.autocast(device_type=device.type, dtype=dtype, enabled=amp):
        if head_only(loop, cfg):
            losses = _head_step_losses(loop.model, feats, targs)
        else:
            out = loop.model(feats, build_map=True)
            losses = loop.model.loss(out, targs)
    total = losses["total"]
    if not torch.isfinite(total):
        bad = {k: float(v.detach()) for k, v in losses.items()}
        raise RunFailure(f"non-finite loss at step {loop.step} (epoch {loop.epoch}): {bad}; "
                         "the last good checkpoint is kept")
    loop.optimizer.zero_grad(set_to_none=True)
    if loop.scaler is not None:
        loop.scaler.scale(total).backward()
        loop.scaler.unscale_(loop.optimizer)
    else:
        total.backward()
    grad_norm = _grad_norm(loop.model, cfg.grad_clip)
    if loop.scaler is not None:
        loop.scaler.step(loop.optimizer)
        loop.scaler.update()
    else:
        loop.optimizer.step()
    lr = loop.schedule.lr_at(loop.schedule.step_count)  # the rate this update used (lr_mult 1)
    loop.schedule.step()
    loop.step += 1
    return {**{k: float(v.detach()) for k, v in losses.items()}, **loop.model.head.step_scalars(),
            "lr": lr, "grad_norm": grad_norm}


def _grad_norm(model: torch.nn.Module, clip: float | None) -> float:
    """The global L2 norm of the gradients before clipping (and the clip itself, when set)."""
    if clip is not None:
        return float(torch.nn.utils.clip_grad_norm_(model.parameters(), clip))
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    return float(torch.nn.utils.get_total_norm(grads)) if grads else 0.0


def _run_epoch(loop: _Loop, dataset: Dataset, cfg: TrainConfig, device: torch.device,
               steps_per_epoch: int, tracker: Trackers) -> tuple[dict[str, float], float]:
    """One epoch; per-step scalars go to the tracker, the mean of every loss term is returned."""
    order = epoch_order(len(dataset), cfg.seed, loop.epoch)
    # its own generator: worker seeds then come from (seed, epoch), not from the global RNG
    loader = DataLoader(dataset, batch_size=cfg.batch_size, sampler=order, collate_fn=collate,
                        num_workers=cfg.num_workers,
                        generator=torch.Generator().manual_seed(cfg.seed * 100_003 + loop.epoch))
    loop.model.train()
    alone = head_only(loop, cfg)
    if alone:  # the rest frozen as it will plan: batch-norm statistics stay put
        for part in (loop.model.image_backbone, loop.model.lidar_backbone, loop.model.fusion):
            part.eval()
    sums: dict[str, float] = {}
    n = samples = 0
    phase = " (head only)" if alone else ""
    bar = progress(total=steps_per_epoch, desc=f"epoch {loop.epoch + 1}/{cfg.epochs + cfg.head_epochs}{phase}")
    start = tick = time.perf_counter()
    with bar:
        for feats, targs in loader:
            if n >= steps_per_epoch:
                break
            step = _train_step(loop, feats, targs, cfg, device)
            batch, now = len(targs.token), time.perf_counter()
            # samples/s over the whole step, data loading included: what an epoch actually costs
            step["samples_per_s"], tick = batch / max(now - tick, 1e-9), now
            if loop.step % cfg.log_every == 0:
                tracker.log({f"train/{k}": v for k, v in step.items()}, step=loop.step, epoch=loop.epoch + 1)
            for k, v in step.items():
                if k not in STEP_ONLY:
                    sums[k] = sums.get(k, 0.0) + v
            n, samples = n + 1, samples + batch
            bar.set_postfix_str(f"loss {step['total']:.4f}, {step['samples_per_s']:.1f} samples/s")
            bar.update(1)
    means = {k: v / max(n, 1) for k, v in sums.items()}
    return means, samples / max(time.perf_counter() - start, 1e-9)


def _epoch_scalars(means: dict[str, float], samples_per_s: float) -> dict[str, float]:
    """An epoch's curve points: train means, `val_*` terms as `val/*`, the epoch's throughput."""
    out = {f"val/{k[4:]}" if k.startswith("val_") else f"epoch/{k}": v for k, v in means.items()}
    return {**out, "epoch/samples_per_s": samples_per_s}


def train(model_cfg: PlannerConfig, train_cfg: TrainConfig, data: Dataset | DataConfig, run_dir: str | Path,
          *, resume: bool = True, preset: Preset | None = None, anchors=None,
          device: str | torch.device | None = None, stop_after: int | None = None,
          val_data: Dataset | None = None, scorer=None) -> TrainResult:
    """Train a Planner; resume from `run_dir/checkpoint.pt` when it exists and `resume` is set.

    Args:
        model_cfg, train_cfg: the `model:` and `train:` blocks.
        data: the train split's DataConfig (generated on first use) or an in-memory Dataset of
            (Features, Targets) pairs (then give `preset`, unless the dataset has `.preset`).
        run_dir: where checkpoints, `train_log.jsonl` and the curves (`scalars.csv`, `tb/`:
            gfexp/tracking.py, `train_cfg.trackers`) go.
        anchors: [K, 8, 2] cascade anchors; default: the dataset's.
        device: default CUDA when available, else CPU.
        stop_after: end this call after that many epochs (a preempted or time-sliced job); a later
            call resumes. Unset: train to `train_cfg.epochs`.
        val_data: scored after every epoch (`val_*` terms in the history and the log); default the
            DataConfig's val split, none for an in-memory dataset.
        scorer: the experiment's `eval:` block (EvalConfig), whose scorer and reference configs give
            the targets of a head that learns the scorer's sub-scores (the `scorer` head); default NAVSIM's.
    Raises:
        RunFailure: a non-finite loss (the message names the step).
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    dataset, preset = resolve_data(data, preset)
    val_set = resolve_val(data, val_data)
    if len(dataset) == 0:
        raise UserError("the training split is empty", key="data.train_scenes")
    head_cls = HEAD.get(model_cfg.head.name, key="model.head.name")
    k = head_cls.anchor_count(model_cfg.head.params)
    anchors_t = None if k is None else resolve_anchors(dataset, anchors, k,
                                                        key=f"model.head.params.{head_cls.vocabulary_key}")
    seed_everything(train_cfg.seed)
    model = build_planner(model_cfg, preset, anchors=anchors_t).to(device)
    model.head.bind_data([d for d in (dataset, val_set) if d is not None],  # e.g. the scorer head's targets
                         **({} if scorer is None else {"config": scorer.scorer, "reference": scorer.reference}))
    steps_per_epoch = math.ceil(len(dataset) / train_cfg.batch_size)
    if train_cfg.max_steps_per_epoch is not None:
        steps_per_epoch = min(steps_per_epoch, train_cfg.max_steps_per_epoch)
    optimizer = torch.optim.AdamW(model.param_groups(train_cfg.lr, train_cfg.image_lr_mult),
                                  lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    schedule = WarmupCosine(optimizer, lr=train_cfg.lr, min_lr=train_cfg.min_lr,
                            warmup_steps=train_cfg.warmup_epochs * steps_per_epoch,
                            total_steps=train_cfg.epochs * steps_per_epoch,
                            restart_steps=train_cfg.head_epochs * steps_per_epoch)
    use_scaler = train_cfg.amp and device.type == "cuda" and train_cfg.amp_dtype == "float16"
    loop = _Loop(model, optimizer, schedule, torch.amp.GradScaler("cuda") if use_scaler else None, preset.name)
    state = resume_state(run_dir, device) if resume else None
    resumed = state is not None
    if resumed:
        loop.restore(state)
    tracker = open_trackers(train_cfg.trackers, run_dir, resume_step=loop.step if resumed else None,
                            params=_flat_params(model_cfg, train_cfg))
    try:
        _epochs(loop, dataset, val_set, model_cfg, train_cfg, device, steps_per_epoch, stop_after,
                run_dir, tracker)
    except BaseException:  # a failed run keeps its curves up to its last step, and says it failed
        tracker.close(failed=True)
        raise
    tracker.close()
    return TrainResult(run_dir, run_dir / CHECKPOINT, loop.epoch, loop.step, loop.history)


def _epochs(loop, dataset, val_set, model_cfg, train_cfg, device, steps_per_epoch, stop_after,
            run_dir: Path, tracker: Trackers) -> None:
    done_here = 0
    epochs = train_cfg.epochs + train_cfg.head_epochs
    while loop.epoch < epochs and (stop_after is None or done_here < stop_after):
        means, samples_per_s = _run_epoch(loop, dataset, train_cfg, device, steps_per_epoch, tracker)
        if val_set is not None and len(val_set):
            means.update(validation_losses(loop.model, val_set, train_cfg.batch_size, device))
        loop.epoch += 1
        done_here += 1
        loop.history.append(means)
        tracker.log(_epoch_scalars(means, samples_per_s), step=loop.step, epoch=loop.epoch)
        if loop.epoch % train_cfg.checkpoint_every == 0 or loop.epoch == epochs:
            save_checkpoint(run_dir, loop.state(model_cfg, train_cfg))
        with open(run_dir / LOG, "a") as f:
            f.write(json.dumps({"epoch": loop.epoch, "step": loop.step, **means}) + "\n")


def _flat_params(model_cfg: PlannerConfig, train_cfg: TrainConfig) -> dict[str, object]:
    """The model and train blocks as dotted keys, the hyper-parameters an MLflow run records."""
    out: dict[str, object] = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict) and value:
            for k, v in value.items():
                walk(f"{prefix}.{k}", v)
        else:
            out[prefix] = value

    walk("model", model_cfg.model_dump(mode="json"))
    walk("train", train_cfg.model_dump(mode="json"))
    return out


"""`gfexp bench train [--preset tiny] [--batch N] [--steps N] [--threads N] [--head NAME]`: training throughput.

One full training step per timing: forward with the map branch (`build_map=True`), every loss term,
backward, AdamW step (the lr / weight decay / image-backbone multiplier of `TrainConfig`), as
`gfexp.train._train_step` does (it never autocasts on CPU, hence this bench's own step). Inputs are
contract-shaped random batches (`random_sample`, no dataset generation). Each backend runs in fp32
and under bf16 autocast (`--no-bf16` skips it) from the same initial weights; backends and dtypes
are interleaved round by round so that load drift hits all of them alike; the first `--warmup`
steps of each are not timed; figures are medians. `--profile K` prints each backend's top K ops of
one fp32 step (torch.profiler) to stderr. On a shared or loaded machine `--threads 1` gives the
steadier numbers: with more threads than free cores every op waits at its thread barrier.

Figures, per backend (flatten, bev, gaussian; head `cascade` unless `--head`):

    train/<backend>/samples_per_s        batch / median fp32 step time
    train/<backend>/samples_per_s_bf16   the same under bf16 autocast
    train/<backend>/vs_flatten           fp32 step time / flatten's (backends other than flatten)
    train/<backend>/bf16_loss_rel_diff   |loss_bf16 - loss_fp32| / |loss_fp32| of the first step,
                                         same batch, weights and RNG state (dropout masks)

Model widths (`--widths`, recorded in every note): `smoke` is the smoke sweep's shrunk backends and
head (sweeps/smoke.yaml: width 64, one or two blocks), the default at `tiny` because the component
defaults take ~90 s per bev step on 2 loaded CPU cores there; `small` is the small scale's model
(what its runs train: sweeps/base/small.yaml under sweeps/scales/small.yaml's component_params, as
the sweep loader resolves them, map params included), the default at `small`; `paper` is the
paper's planner (ResNet34 backbones, every backend and head at its default size), the default at
`paper`; `default`
is `PlannerConfig()`'s (tiny_cnn backbones, component defaults), the default at any other preset;
`tiny` is the fusion package's TINY_PARAMS (the unit tests' widths). The machine block records the
CPU's bf16 units (avx512_bf16, AMX): without them bf16 autocast on CPU is emulated and slow.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gfexp.bench import Figure
from gfexp.configbase import Component
from gfexp.data.contract import PRESETS, Preset, collate, random_sample
from gfexp.errors import RunFailure, UserError, check_choice

BACKENDS = ("flatten", "bev", "gaussian")
WIDTHS = ("auto", "smoke", "small", "paper", "default", "tiny")

# sweeps/smoke.yaml's `variants` and `zip.head` (tests/eval/test_benches.py keeps them in step)
SMOKE_FUSION: dict[str, dict] = {
    "flatten": {"dim": 64, "n_layer": 1},
    "bev": {"dim": 64, "bev_size": 32, "num_layers": 1, "num_convs": 1},
    "gaussian": {"dim": 64, "num_gaussians": 128, "num_blocks": 2},
}
SMOKE_HEAD: dict[str, dict] = {"mlp": {}, "cascade": {"dim": 64, "ffn_dim": 128, "num_heads": 4}}
LOSSY_BF16 = 1e-2  # a first-step loss further than this (relative) from fp32's is flagged
# The small scale's sweep layer (base + component_params), read as the small sweeps read it; a
# checkout's file (the package does not ship sweeps).
SMALL_SCALE = Path(__file__).resolve().parents[2] / "sweeps" / "scales" / "small.yaml"


def resolve_widths(widths: str, preset: str) -> str:
    if widths != "auto":
        return widths
    return {"tiny": "smoke", "small": "small", "paper": "paper"}.get(preset, "default")


def scale_model(backend: str, head: str, scale: Path = SMALL_SCALE) -> dict:
    """The resolved `model:` block of a run at a scale (`scale`: a sweeps/scales/ file) with this
    fusion backend and head: the run a small sweep row naming them gets (its base, then the
    component_params of the components it names), expanded by `gfexp.sweep.load_sweep` itself.
    A component the base already uses is not renamed, so it keeps the base's params."""
    from gfexp.sweep import load_sweep

    if not scale.is_file():
        raise UserError("scale file not found (run from a gfexp checkout)", key="--widths", value="small",
                        details=str(scale))
    file = str(scale.with_name("_bench_train.yaml"))  # where relative paths resolve; never written
    (run,) = load_sweep({"name": "bench_train", "extends": scale.name, "seeds": [0]}, file=file).runs
    model = run.config["model"]
    rows = {k: {"name": v} for k, v in (("model.fusion", backend), ("model.head", head))
            if model[k.split(".")[1]]["name"] != v}
    if not rows:
        return model
    sweep = load_sweep({"name": "bench_train", "extends": scale.name, "seeds": [0], "variants": {"bench": rows}},
                       file=file)
    return sweep.runs[0].config["model"]


def planner_config(backend: str, head: str, widths: str):
    """The `model:` block timed for `backend` at `widths` (one of WIDTHS less auto)."""
    from gfexp.models.config import PlannerConfig
    from gfexp.models.fusion import TINY_PARAMS

    if widths == "small":
        return PlannerConfig.model_validate(scale_model(backend, head))
    if widths == "paper":
        resnet = Component(name="resnet34")
        return PlannerConfig(image_backbone=resnet, lidar_backbone=resnet, fusion=Component(name=backend),
                             head=Component(name=head))
    fusion = {"smoke": SMOKE_FUSION, "tiny": TINY_PARAMS}.get(widths, {}).get(backend, {})
    head_params = SMOKE_HEAD.get(head, {}) if widths == "smoke" else {}
    return PlannerConfig(fusion=Component(name=backend, params=dict(fusion)),
                         head=Component(name=head, params=dict(head_params)))


def describe(cfg) -> str:
    """One line: backbones, fusion and head with their non-default params."""
    def comp(c: Component) -> str:
        return c.name + (f"({', '.join(f'{k}={v}' for k, v in c.params.items())})" if c.params else "")

    backbones = comp(cfg.image_backbone) + ("" if cfg.lidar_backbone == cfg.image_backbone
                                            else " / " + comp(cfg.lidar_backbone))
    return f"{backbones} + {comp(cfg.fusion)} + {comp(cfg.head)}"


def random_batch(preset: Preset, batch: int, seed: int = 0):
    """`batch` contract-shaped random samples, collated (Features, Targets)."""
    return collate([random_sample(preset, seed=seed + i, token=f"random-{seed + i}") for i in range(batch)])


class _Run:
    """One backend's model and optimizer; steps in fp32 or under bf16 autocast."""

    def __init__(self, cfg, preset: Preset, device: torch.device, seed: int):
        from gfexp.models.planner import build_planner
        from gfexp.train_config import TrainConfig

        torch.manual_seed(seed)
        self.model = build_planner(cfg, preset).to(device).train()
        self.initial = copy.deepcopy(self.model.state_dict())
        t = TrainConfig()
        self.optimizer = torch.optim.AdamW(self.model.param_groups(t.lr, t.image_lr_mult), lr=t.lr,
                                           weight_decay=t.weight_decay)
        self.device, self.seed = device, seed
        self.sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    def step(self, feats, targs, *, bf16: bool) -> float:
        """One training step; returns the loss."""
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=bf16):
            out = self.model(feats, build_map=True)
            losses = self.model.loss(out, targs)
        total = losses["total"]
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        return float(total.detach())

    def first_loss(self, feats, targs, *, bf16: bool) -> float:
        """The loss of a step from the initial weights and RNG state (same for both dtypes)."""
        self.model.load_state_dict(self.initial)
        torch.manual_seed(self.seed)
        return self.step(feats, targs, bf16=bf16)

    def timed(self, feats, targs, *, bf16: bool) -> float:
        self.sync()
        start = time.perf_counter()
        loss = self.step(feats, targs, bf16=bf16)
        self.sync()
        if not math.isfinite(loss):
            raise RunFailure(f"non-finite training loss {loss} while timing")
        return (time.perf_counter() - start) * 1e3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="tiny", help=f"input sizes, one of {', '.join(sorted(PRESETS))}")
    parser.add_argument("--backends", default=",".join(BACKENDS), help="comma-separated fusion backends")
    parser.add_argument("--head", default="cascade", help="planning head (registry name)")
    parser.add_argument("--widths", default="auto", help=f"model sizes, one of {', '.join(WIDTHS)} (see above)")
    parser.add_argument("--batch", type=int, default=4, help="samples per step (the smoke sweep's 4)")
    parser.add_argument("--steps", type=int, default=5, help="timed steps per backend and dtype")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first (the first is the loss check)")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds (steps are split over them)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--no-bf16", action="store_true", help="time fp32 only")
    parser.add_argument("--profile", type=int, default=0, metavar="K",
                        help="also profile one fp32 step per backend and print its top K ops to stderr")


def check_args(args) -> list[str]:
    if args.preset not in PRESETS:
        raise UserError("unknown preset", key="--preset", value=args.preset, allowed=sorted(PRESETS))
    check_choice(args.widths, WIDTHS, key="--widths")
    from gfexp.registry import HEAD

    HEAD.get(args.head, key="--head")
    names = [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in names:
        check_choice(b, BACKENDS, key="--backends")
    for key in ("batch", "steps"):
        if getattr(args, key) < 1:
            raise UserError("must be at least 1", key=f"--{key}", value=getattr(args, key))
    if args.warmup < 1:
        raise UserError("must be at least 1 (the first step is the bf16 loss check)", key="--warmup",
                        value=args.warmup)
    if args.threads is not None and args.threads < 1:
        raise UserError("must be at least 1", key="--threads", value=args.threads)
    return names


def profile_step(run: _Run, feats, targs, rows: int, title: str) -> str:
    """Top `rows` ops (self CPU time) of one fp32 step, as torch.profiler's table."""
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if run.device.type == "cuda" else [])
    with profile(activities=activities) as prof:
        run.step(feats, targs, bf16=False)
        run.sync()
    key = "self_cuda_time_total" if run.device.type == "cuda" else "self_cpu_time_total"
    return f"profile: {title}\n" + prof.key_averages().table(sort_by=key, row_limit=rows)


def run(args: argparse.Namespace) -> list[Figure]:
    names = check_args(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    preset = Preset.get(args.preset)
    widths = resolve_widths(args.widths, args.preset)
    feats, targs = random_batch(preset, args.batch)
    feats, targs = feats.to(device), targs.to(device)
    dtypes = (False,) if args.no_bf16 else (False, True)
    runs, cfgs, loss = {}, {}, {}
    for name in names:
        cfgs[name] = planner_config(name, args.head, widths)
        runs[name] = _Run(cfgs[name], preset, device, seed=0)
        for bf16 in dtypes:  # warm-up; the first step of each dtype is the loss check
            loss[name, bf16] = runs[name].first_loss(feats, targs, bf16=bf16)
            for _ in range(args.warmup - 1):
                runs[name].step(feats, targs, bf16=bf16)
    rounds = max(1, min(args.rounds, args.steps))
    times: dict[tuple[str, bool], list[float]] = {(n, d): [] for n in names for d in dtypes}
    for r in range(rounds):
        steps = args.steps // rounds + (1 if r < args.steps % rounds else 0)
        for name in names:
            for bf16 in dtypes:
                times[name, bf16] += [runs[name].timed(feats, targs, bf16=bf16) for _ in range(steps)]
    if args.profile:
        for name in names:
            title = f"{describe(cfgs[name])}, batch {args.batch}, {torch.get_num_threads()} threads"
            print(profile_step(runs[name], feats, targs, args.profile, title), file=sys.stderr)

    where = (f"{device.type}, {torch.get_num_threads()} threads" if device.type == "cpu"
             else torch.cuda.get_device_name(device))
    med = {k: float(np.median(v)) for k, v in times.items()}
    source = f" ({SMALL_SCALE.relative_to(SMALL_SCALE.parents[2])})" if widths == "small" else ""
    figures = []
    for name in names:
        ms = med[name, False]
        common = (f"batch {args.batch} at {args.preset}, median of {args.steps} steps after {args.warmup} "
                  f"warm-up, {where}; widths {widths}{source}: {describe(cfgs[name])}")
        figures.append(Figure(f"train/{name}/samples_per_s", args.batch * 1e3 / ms, "samples/s", None,
                              f"fp32, {ms:.1f} ms/step; {common}"))
        rel = (abs(loss[name, True] - loss[name, False]) / max(abs(loss[name, False]), 1e-12)
               if True in dtypes else None)
        if rel is not None:
            ms16 = med[name, True]
            verdict = "bf16 LOST accuracy" if rel > LOSSY_BF16 else "bf16 kept accuracy"
            figures.append(Figure(f"train/{name}/samples_per_s_bf16", args.batch * 1e3 / ms16, "samples/s",
                                  None, f"bf16 autocast, {ms16:.1f} ms/step ({ms / ms16:.2f}x fp32); {verdict} "
                                        f"(first-step loss {rel:.1e} off fp32's, flagged above {LOSSY_BF16:g})"))
        if name != "flatten" and "flatten" in names:
            figures.append(Figure(f"train/{name}/vs_flatten", ms / med["flatten", False], "x", None,
                                  f"fp32 step time / flatten's ({ms:.1f} / {med['flatten', False]:.1f} ms)"))
        if rel is not None:
            figures.append(Figure(f"train/{name}/bf16_loss_rel_diff", rel, "rel", None,
                                  f"first step: fp32 loss {loss[name, False]:.6g}, bf16 {loss[name, True]:.6g}"))
    return figures

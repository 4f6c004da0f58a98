"""Is a trained planner's plan limited by its features or by its head? (issue 8, docs/design.md)

For each trained mlp run: its scene representation is computed once, frozen (eval mode), for every
train and test sample; then a fresh mlp head with the run's own params is trained on the frozen
train features for as many steps as the run took, and both heads are scored on the test split by
the mean absolute error to the expert's 8 x 3 poses (the L1 of the training loss, in metres and
radians). A fresh head far better than the trained one means the features carried the plan only
late in training: the head could not follow them. For Gaussian runs the fresh head is also trained
on each branch's half of the tokens ([f_exp; f_imp]).

    python results/frozen_probe.py RUN_ID [RUN_ID ...]     # -> results/learning/frozen_probe.json
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "learning" / "frozen_probe.json"


@torch.no_grad()
def frozen_features(model, dataset, batch_size: int = 16) -> dict[str, torch.Tensor]:
    """The SceneRepr's tokens, positions and status of every sample, and the expert trajectory."""
    from gfexp.eval.commands import batches

    parts: dict[str, list[torch.Tensor]] = {"tokens": [], "positions": [], "status": [], "trajectory": []}
    for feats, targs in batches(dataset, batch_size, desc="features"):
        scene = model.fusion(feats, model.image_backbone, model.lidar_backbone)
        for key, value in (("tokens", scene.tokens), ("positions", scene.positions), ("status", scene.status),
                           ("trajectory", targs.trajectory)):
            parts[key].append(value)
    return {k: torch.cat(v) for k, v in parts.items()}


@torch.no_grad()
def test_l1(head, data: dict[str, torch.Tensor]) -> float:
    from gfexp.models.repr import SceneRepr

    head.eval()
    out = head(SceneRepr(tokens=data["tokens"], positions=data["positions"], status=data["status"]))
    return float((out.trajectory - data["trajectory"]).abs().mean())


def fit_fresh_head(cfg, train: dict[str, torch.Tensor], steps: int, *, seed: int = 0):
    """A new head of the run's kind and params, trained with the run's lr, batch and cosine decay to 0."""
    from gfexp.models.heads.mlp import MLPHead
    from gfexp.models.repr import ReprSpec, SceneRepr
    from gfexp.train import WarmupCosine

    torch.manual_seed(seed)
    spec = ReprSpec(dim=train["tokens"].shape[-1], num_tokens=train["tokens"].shape[1])
    head = MLPHead.from_config(cfg.model.head.params, spec)
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    schedule = WarmupCosine(opt, lr=cfg.train.lr, min_lr=0.0, warmup_steps=0, total_steps=steps)
    n, batch = len(train["tokens"]), cfg.train.batch_size
    head.train()
    for _ in range(steps):
        idx = torch.randint(0, n, (batch,))
        out = head(SceneRepr(tokens=train["tokens"][idx], positions=train["positions"][idx],
                             status=train["status"][idx]))
        loss = (out.trajectory - train["trajectory"][idx]).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        schedule.step()
    return head


def probe(run_id: str, store: Path) -> dict:
    from gfexp.config import load_experiment
    from gfexp.data.sources.base import open_split
    from gfexp.train import planner_from_checkpoint

    run = store / run_id
    cfg = load_experiment(run / "config.yaml", check_components=False)
    if cfg.model.head.name != "mlp":
        raise SystemExit(f"{run}: the probe trains mlp heads; this run's head is {cfg.model.head.name!r}")
    model = planner_from_checkpoint(run / "checkpoint.pt")
    train, test = (frozen_features(model, open_split(cfg.data, s)) for s in ("train", "test"))
    steps = cfg.train.epochs * math.ceil(len(train["tokens"]) / cfg.train.batch_size)
    row = {"run": run_id, "fusion": cfg.model.fusion.name, "seed": cfg.seed, "steps": steps,
           "trained_head": test_l1(model.head, test),
           "fresh_head": test_l1(fit_fresh_head(cfg, train, steps), test)}
    if cfg.model.fusion.name == "gaussian" and cfg.model.fusion.params.get("explicit", True) \
            and cfg.model.fusion.params.get("implicit", True):
        width = model.fusion.dim  # tokens = [f_exp (dim); f_imp]
        for name, part in (("f_exp", slice(0, width)), ("f_imp", slice(width, None))):
            tr, te = ({**d, "tokens": d["tokens"][..., part]} for d in (train, test))
            row[f"fresh_head_{name}"] = test_l1(fit_fresh_head(cfg, tr, steps), te)
    print(json.dumps(row), flush=True)
    return row


def main() -> None:
    from gfexp.runner import environment

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run ids of mlp runs in the store")
    ap.add_argument("--store", type=Path, default=ROOT / "results" / "runs")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    start = time.time()
    rows = [probe(r, args.store) for r in args.runs]
    env = environment()
    record = {"command": "python results/frozen_probe.py " + " ".join(args.runs), "commit": env["git_commit"],
              "machine": f"{platform.platform()}, {env['cpu_count']} cores, {args.threads} thread(s)",
              "wall_s": round(time.time() - start, 1), "unit": "test L1 to the expert's poses (m, rad)",
              "rows": rows}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()

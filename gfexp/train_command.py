"""`gfexp train CONFIG.yaml [KEY=VALUE ...] [--out DIR]`: train one experiment config.

    gfexp train cfg.yaml                                  # results/runs/<config name>/
    gfexp train cfg.yaml train.lr=1.0e-3 train.epochs=2 --out results/runs/lr-1e-3
    gfexp eval results/runs/lr-1e-3                       # reads the folder's config.yaml

The run folder gets `config.yaml`, the resolved config with the overrides applied (what
`gfexp eval DIR` reads, and what the store's run id hashes), beside `checkpoint.pt`. A folder whose
checkpoint was trained with another config is refused unless `--no-resume`: resuming it would mix
two configs in one set of weights. torch is imported in `main` only, so `--help` answers at once.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gfexp.errors import UserError
from gfexp.overrides import add_argument as add_override_argument
from gfexp.store import inside

DEFAULT_ROOT = "results/runs"  # where a run folder named after the config goes
CONFIG = "config.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="experiment YAML with data:, model: and train: blocks")
    add_override_argument(parser, what="this run")
    parser.add_argument("--out", default=None, help=f"run folder (default {DEFAULT_ROOT}/<config name>)")
    parser.add_argument("--no-resume", action="store_true", help="start over even if a checkpoint exists")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if available)")


def main(args: argparse.Namespace) -> int:
    from gfexp.config import load_experiment
    from gfexp.overrides import override_config

    cfg = override_config(load_experiment(args.config), args.overrides, file=args.config)
    # `name` is a SafeName (no separators, no '..'); the check below also catches a planted symlink.
    out = Path(args.out) if args.out else inside(DEFAULT_ROOT, Path(DEFAULT_ROOT) / cfg.name,
                                                 what=DEFAULT_ROOT)
    write_run_config(out, cfg, resume=not args.no_resume)
    from gfexp.train import train  # torch: only once the config is known to be good

    result = train(cfg.model, cfg.train, cfg.data, out, resume=not args.no_resume, device=args.device,
                   scorer=cfg.eval)
    print(f"trained {result.epochs_done} epochs ({result.steps} steps), final loss "
          f"{result.final_loss:.4f}; checkpoint {result.checkpoint}; config {out / CONFIG}")
    return 0


def write_run_config(out: Path, cfg, *, resume: bool) -> None:
    """Write `out/config.yaml`; refuse when resuming a checkpoint trained under another config."""
    from gfexp.config import dump_yaml, read_yaml, resolved_dict
    from gfexp.io import write_atomic
    from gfexp.sweep import run_id

    path, new = out / CONFIG, resolved_dict(cfg)
    if resume and (out / "checkpoint.pt").is_file() and path.is_file():
        old = read_yaml(path)
        if not isinstance(old, dict) or run_id(old) != run_id(new):
            keys = changed_keys(old if isinstance(old, dict) else {}, new)
            raise UserError("the folder holds a checkpoint trained with another config (resuming would "
                            "mix the two); pass --no-resume to start over, or --out for a new folder",
                            file=str(path), key=keys[0] if keys else None,
                            details=f"differs at: {', '.join(keys)}" if keys else None)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(path, dump_yaml(cfg))


def changed_keys(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two config trees (the non-semantic ones left out)."""
    from gfexp.sweep import NON_SEMANTIC_KEYS

    out = []
    for key in dict.fromkeys([*old, *new]):
        dotted = f"{prefix}{key}"
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += changed_keys(a, b, f"{dotted}.")
        elif a != b and dotted not in NON_SEMANTIC_KEYS:
            out.append(dotted)
    return out

"""Render results/learning.md (issue 8's evidence) from the store of sweeps/learning_small.yaml.

    gfexp run sweeps/learning_small.yaml        # the runs (resumable; hours of CPU for 3 seeds)
    python results/learning.py                  # this page, from the store alone: nothing reruns

For every fusion backend x head: test EPDMS mean and std over the finished seeds beside the
baseline planners' on the same split, map mIoU beside the no-input prior (each cell's most common
training class), vehicle and centreline IoU, and for anchor heads the diagnosis of `gfexp diagnose`
(top-1 agreement with the anchor nearest the expert, the share of the favourite anchor). Each of the
issue's criteria is marked met / not met, or pending while a row has fewer than 3 finished seeds.
Training and validation loss curves per run go to results/learning/<variant>-<head>-s<seed>.png.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gfexp.eval.config import SCORER_VERSION

ROOT = Path(__file__).resolve().parents[1]
SWEEP = "sweeps/learning_small.yaml"
BACKENDS = ("flatten", "bev", "gaussian")
HEADS = ("mlp", "cascade")
FLOORS = ("standstill", "constant_velocity", "ego_mlp")  # to beat by MARGIN EPDMS points
REFERENCES = ("pdm_closed", "expert")
MARGIN, MAX_STD, PRIOR_RATIO, SEEDS = 5.0, 3.0, 1.5, 3
# The same sweep before the issue-8 fixes of the mlp head (status path, 10 m output units) and the map
# heads (cell prior): its runs are still in the store, so the page shows what the fixes changed.
BEFORE = "35097c4"


def head_commit() -> str:
    import subprocess

    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    return out.stdout.strip() or "?"


def load_runs(sweep_file: str, store_root: Path):
    from gfexp.eval.records import run_metrics
    from gfexp.store import Store
    from gfexp.sweep import load_sweep

    sweep = load_sweep(ROOT / sweep_file)
    store = Store(store_root)
    rows = defaultdict(list)  # (variant, head) -> [run records]
    for run in sweep.runs:
        d = store.run_dir(run.id)
        status = json.loads((d / "status.json").read_text()) if (d / "status.json").is_file() else {}
        rec = {"id": run.id, "axes": run.axes, "seed": run.config["seed"], "state": status.get("state", "new"),
               "status": status, "dir": d}
        if rec["state"] == "done":
            # the evaluation under today's scorer (gfexp.eval.records), not the one made at training
            rec["metrics"] = run_metrics(store, run)
            rec["env"] = json.loads((d / "env.json").read_text()) if (d / "env.json").is_file() else {}
            if not rec["metrics"]:
                rec["state"] = "trained, evaluation not recorded"  # `gfexp run SWEEP` records it
        rows[(run.axes["variant"], run.axes.get("head", "mlp"))].append(rec)
    return sweep, rows


def load_before(store_root: Path):
    """The rows of SWEEP (and its base) as they were at commit BEFORE, from the store."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        for rel in (SWEEP, "sweeps/base/small.yaml"):
            text = subprocess.run(["git", "show", f"{BEFORE}:{rel}"], cwd=ROOT, capture_output=True,
                                  text=True, check=True).stdout
            (Path(tmp) / rel).parent.mkdir(parents=True, exist_ok=True)
            (Path(tmp) / rel).write_text(text)
        return load_runs(str(Path(tmp) / SWEEP), store_root)[1]


def before_table(before, now) -> list[str]:
    """EPDMS, free-driving EPDMS, mIoU and centreline IoU per trained row, before and after the fixes."""
    out = ["| planner | EPDMS before | EPDMS now | free driving before | free driving now | mIoU before "
           "| mIoU now | centreline IoU before | centreline IoU now |", "| --- " * 9 + "|"]

    def cell(recs, key, scale=100):
        done = [r for r in recs if r["state"] == "done"]
        m, sd = stats([scale * r["metrics"].get(key, np.nan) for r in done])
        return f"{mean_std(m, sd)} (n={len(done)})" if done else "–"

    for backend in BACKENDS:
        for head in HEADS:
            b, n = before.get((backend, head), []), now.get((backend, head), [])
            cells = [cell(x, k) for k in ("epdms", "epdms/free_driving", "miou", "iou/centerline") for x in (b, n)]
            out.append(f"| {backend} + {head} | " + " | ".join(cells) + " |")
    return out


def stats(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(a.mean()) if a.size else np.nan, float(a.std(ddof=1)) if a.size > 1 else np.nan


def diagnosis(rec, out_dir: Path) -> dict:
    """`gfexp diagnose` of one finished run (cached beside the page: it reruns inference only)."""
    cache = out_dir / f"diagnose-{rec['id']}.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    from gfexp.eval.commands import resolve_target
    from gfexp.eval.diagnose import diagnose

    cfg, ckpt, _ = resolve_target(str(rec["dir"]), None)
    report = diagnose(cfg, ckpt, split=cfg.eval.split, baselines=(), device="cpu")
    cache.write_text(json.dumps(report, indent=1, default=float))
    return report


def curve(rec, path: Path) -> bool:
    """Train and validation total loss per epoch of one run, as a PNG; False without a log."""
    from gfexp.tracking import read_epoch_curves

    curves = read_epoch_curves(rec["dir"], "total")
    if curves is None:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3))
    ax.plot(list(curves.train), list(curves.train.values()), "o-", label="train")
    if curves.val:
        ax.plot(list(curves.val), list(curves.val.values()), "s--", label="validation")
    ax.set(xlabel="epoch", ylabel="total loss", title=f"{rec['axes']['variant']} + {rec['axes'].get('head')} "
           f"(seed {rec['seed']})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def num(value: float, fmt: str = ".1f") -> str:
    return "–" if value is None or not np.isfinite(value) else format(value, fmt)


def mean_std(m: float, s: float) -> str:
    return num(m) if not np.isfinite(s) else f"{num(m)} ± {num(s)}"


def per_kind(rows) -> list[str]:
    """EPDMS per scenario kind (mean over finished seeds) for every planner of the sweep."""
    kinds = sorted({k.split("/", 1)[1] for recs in rows.values() for r in recs if r["state"] == "done"
                    for k in r["metrics"] if k.startswith("epdms/")})
    out = ["| planner | " + " | ".join(kinds) + " |", "| --- " * (len(kinds) + 1) + "|"]
    order = [(n, "mlp") for n in (*FLOORS, *REFERENCES)] + [(b, h) for b in BACKENDS for h in HEADS]
    for key in order:
        done = [r for r in rows.get(key, []) if r["state"] == "done"]
        if not done:
            continue
        cells = [num(stats([100 * r["metrics"].get(f"epdms/{k}", np.nan) for r in done])[0]) for k in kinds]
        label = key[0] if key[0] in (*FLOORS, *REFERENCES) else f"{key[0]} + {key[1]}"
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return out


def verdict(ok: bool | None) -> str:
    return "pending" if ok is None else ("met" if ok else "**not met**")


def render(sweep, rows, out_dir: Path, before=None) -> str:
    floors = {name: stats([100 * r["metrics"]["epdms"] for r in rows[(name, "mlp")] if r["state"] == "done"])
              for name in (*FLOORS, *REFERENCES)}
    lines = ["| planner | runs done | EPDMS | PDMS | floor margin | mIoU (prior) | IoU vehicle / centreline "
             "| top-1 agreement (constant) | favourite anchor | wall / run | criteria (beat floors by 5, "
             "std <= 3, mIoU >= 1.5 prior) |", "| --- " * 11 + "|"]
    commits, hosts, walls = set(), set(), []
    for name in (*FLOORS, *REFERENCES):
        done = [r for r in rows[(name, "mlp")] if r["state"] == "done"]
        m, s = floors[name]
        pdms = stats([100 * r["metrics"]["pdms"] for r in done])[0]
        lines.append(f"| {name} (baseline) | {len(done)}/{len(rows[(name, 'mlp')])} | {mean_std(m, s)} | "
                     f"{num(pdms)} | | | | | | | |")
    for backend in BACKENDS:
        for head in HEADS:
            recs = rows[(backend, head)]
            done = [r for r in recs if r["state"] == "done"]
            for r in done:
                commits.add(r["env"].get("git_commit", "?")[:7])
                hosts.add(r["env"].get("platform", "?"))
                walls.append(r["status"].get("duration_s") or np.nan)
                curve(r, out_dir / f"{backend}-{head}-s{r['seed']}.png")
            e_m, e_s = stats([100 * r["metrics"]["epdms"] for r in done])
            p_m = stats([100 * r["metrics"]["pdms"] for r in done])[0]
            diags = [diagnosis(r, out_dir) for r in done]
            miou = stats([100 * r["metrics"].get("miou", np.nan) for r in done])[0]
            prior = stats([100 * d["map"]["prior_miou"] for d in diags if d.get("map")])[0]
            veh = stats([100 * r["metrics"].get("iou/vehicle", 0.0) for r in done])[0]
            cen = stats([100 * r["metrics"].get("iou/centerline", 0.0) for r in done])[0]
            margin = e_m - max(floors[f][0] for f in FLOORS)
            agree = stats([100 * d["anchors"]["top1_agreement"] for d in diags if d.get("anchors")])[0]
            const = stats([100 * d["anchors"]["constant_agreement"] for d in diags if d.get("anchors")])[0]
            fav = stats([100 * d["anchors"]["top_share"] for d in diags if d.get("anchors")])[0]
            wall = stats([r["status"].get("duration_s") or np.nan for r in done])[0]
            complete = len(done) >= SEEDS
            ok_margin = None if not complete else bool(margin >= MARGIN)
            ok_std = None if not complete else bool(e_s <= MAX_STD)
            ok_map = None if not complete else bool(miou >= PRIOR_RATIO * prior and veh > 0 and cen > 0)
            anchors = f"{num(agree, '.0f')} % ({num(const, '.0f')} %)" if head == "cascade" and done else ""
            favourite = f"{num(fav, '.0f')} %" if head == "cascade" and done else ""
            lines.append(
                f"| {backend} + {head} | {len(done)}/{len(recs)} | {mean_std(e_m, e_s)} | {num(p_m)} "
                f"| {num(margin, '+.1f')} | {num(miou)} ({num(prior)}) | {num(veh)} / {num(cen)} | {anchors} "
                f"| {favourite} | {num(wall / 60)} min | {verdict(ok_margin)}, {verdict(ok_std)}, {verdict(ok_map)} |")
    curves = sorted(p.name for p in out_dir.glob("*.png"))
    return "\n".join([
        "# Do trained planners learn from their sensors? (issue 8)", "",
        f"Sweep `{SWEEP}` (the `small` preset: `sweeps/base/small.yaml`), run by `gfexp run {SWEEP}` with the "
        f"local engine, 2 runs at once with one thread each; this page by `python results/learning.py` from the "
        "store alone. Test split: 60 scenes (120 samples) kept by NAVSIM's filter (`data.filter`: a constant-"
        "velocity planner scoring PDMS above 0.8 drops a scene).", "",
        f"Commit(s) of the runs: {', '.join(sorted(commits)) or '-'}; page and diagnoses rendered at commit "
        f"{head_commit()}; machine: {', '.join(sorted(hosts)) or '-'}, "
        "2 cores, no GPU; wall time per run (data generation excluded: the datasets were generated once, "
        "before the sweep) in the table. EPDMS and PDMS in percent, mean ± sample std over the finished seeds; "
        "floor margin = EPDMS minus the best of standstill, constant velocity and the ego-status MLP. "
        f"Every figure is an evaluation by scorer {SCORER_VERSION} (`gfexp.eval.records`: runs trained earlier "
        "were evaluated again; nothing retrained), which no longer lets the human filter forgive EC, as NAVSIM: "
        "that lowered every EPDMS on this page by 3.0 to 4.2 points but constant velocity's (13.1 either way).", "",
        *lines, "",
        "EPDMS per scenario kind (percent, mean over the finished seeds):", "", *per_kind(rows), "",
        *([f"Before the issue-8 fixes of the mlp head (`status_to_trajectory`, `xy_scale_m: 10`) and of every "
           f"map head (`cell_prior`): the same sweep at commit {BEFORE}, whose runs are still in the store "
           "(docs/design.md, \"Making planners learn at CPU budgets\"; the mlp rows differ by all three, "
           "the cascade rows by the cell prior only):", "", *before_table(before, rows), ""]
          if before is not None else []),
        "Loss curves (train and validation total loss per epoch): " + (", ".join(
            f"[{c}](learning/{c})" for c in curves) or "none yet"), ""])


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sweep", default=SWEEP)
    parser.add_argument("--store", default=str(ROOT / "results/runs"))
    args = parser.parse_args()
    out_dir = ROOT / "results" / "learning"
    out_dir.mkdir(parents=True, exist_ok=True)
    sweep, rows = load_runs(args.sweep, Path(args.store))
    text = render(sweep, rows, out_dir, before=load_before(Path(args.store)))
    (ROOT / "results" / "learning.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Render results/learning.md (issue 8's evidence) from the store of sweeps/learning_small.yaml.

    python results/learning.py --generate       # the sweep's datasets, timed once (results/learning/data.json)
    gfexp run sweeps/learning_small.yaml        # the runs (resumable; hours of CPU for 3 seeds)
    python results/learning.py                  # this page, from the store alone: nothing reruns

For every fusion backend x head and each post-processing level of the sweep (the plans as output, and
through the cvxpy smoother): test EPDMS mean and std over the finished seeds beside the
baseline planners' on the same split, map mIoU beside the no-input prior (each cell's most common
training class), vehicle and centreline IoU, and for anchor heads the diagnosis of `gfexp diagnose`
(top-1 agreement with the anchor nearest the expert, the share of the favourite anchor). Each of the
issue's criteria is marked met / not met, or pending while a row has fewer than 3 finished seeds.
Training and validation loss curves per run go to results/learning/<variant>-<head>-s<seed>.png.
"""

from __future__ import annotations

import argparse
import json
import os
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
MAX_WALL_MIN = 20.0  # one run, its data included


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
    rows = defaultdict(list)  # (variant, head, postproc) -> [run records]
    for run in sweep.evaluated:
        d = store.run_dir(run.id)
        status = json.loads((d / "status.json").read_text()) if (d / "status.json").is_file() else {}
        train = run.config.get("train", {})
        rec = {"id": run.id, "axes": run.axes, "seed": run.config["seed"], "state": status.get("state", "new"),
               "status": status, "dir": d, "epochs": (train.get("epochs", 0), train.get("head_epochs", 0))}
        if rec["state"] == "done":
            # the evaluation under today's scorer (gfexp.eval.records), not the one made at training
            rec["metrics"] = run_metrics(store, run)
            rec["env"] = json.loads((d / "env.json").read_text()) if (d / "env.json").is_file() else {}
            if not rec["metrics"]:
                rec["state"] = "trained, evaluation not recorded"  # `gfexp run SWEEP` records it
        rows[(run.axes["variant"], run.axes.get("head", "mlp"), run.axes.get("postproc", "none"))].append(rec)
    return sweep, rows


def dataset_folders(data) -> dict[str, Path]:
    """split -> the folder of a DataConfig's dataset (generated or not)."""
    from gfexp.data.sources.synthetic import GeneratorConfig, dataset_dir

    return {split: dataset_dir(GeneratorConfig.from_data_config(data, split), data.root)
            for split in ("train", "val", "test")}


def data_records(out_dir: Path) -> dict:
    """Dataset folder name -> its generation record (results/learning/data.json)."""
    record_file = out_dir / "data.json"
    return json.loads(record_file.read_text()) if record_file.is_file() else {}


def generate_data(sweep_file: str, out_dir: Path) -> dict:
    """Generate the sweep's datasets (every run shares them) and record, once per dataset, how long
    that took: a run's wall time in the store leaves data generation out, the issue's 20 minutes
    include it. A dataset already on disk keeps its record; one without a record is not timed."""
    import platform
    import time

    from gfexp.data.config import DataConfig
    from gfexp.data.sources.synthetic import ensure_dataset
    from gfexp.sweep import load_sweep

    records = data_records(out_dir)
    sweep = load_sweep(ROOT / sweep_file)
    configs = {json.dumps(run.config["data"], sort_keys=True) for run in sweep.runs}
    for text in sorted(configs):
        data = DataConfig.model_validate(json.loads(text))
        for split, folder in dataset_folders(data).items():
            existed = folder.is_dir()
            start = time.perf_counter()
            ensure_dataset(data, split)
            if folder.name not in records and not existed:
                records[folder.name] = {"wall_s": round(time.perf_counter() - start, 1), "commit": head_commit(),
                                        "machine": f"{platform.platform()}, {os.cpu_count()} cores",
                                        "command": "python results/learning.py --generate"}
    (out_dir / "data.json").write_text(json.dumps(records, indent=1, sort_keys=True))
    return records


def data_wall_s(sweep, out_dir: Path) -> float:
    """Seconds the datasets of the sweep's trained rows took to generate (nan: not recorded)."""
    from gfexp.data.config import DataConfig

    records = data_records(out_dir)
    names = [f.name for f in dataset_folders(DataConfig.model_validate(sweep.runs[0].config["data"])).values()]
    return float(sum(records[n]["wall_s"] for n in names)) if all(n in records for n in names) else np.nan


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
    joint, head = rec.get("epochs", (0, 0))
    if head:  # train.head_epochs: their training loss is the head's terms alone, no map or agents
        ax.axvspan(joint + 0.5, joint + head + 0.5, color="0.85", label="head alone (train: its terms)")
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


def per_kind(rows, post: str) -> list[str]:
    """EPDMS per scenario kind (mean over finished seeds) for every planner of the sweep under one
    post-processing level."""
    kinds = sorted({k.split("/", 1)[1] for key, recs in rows.items() if key[2] == post for r in recs
                    if r["state"] == "done" for k in r["metrics"] if k.startswith("epdms/")})
    out = ["| planner | " + " | ".join(kinds) + " |", "| --- " * (len(kinds) + 1) + "|"]
    order = [(n, "mlp") for n in (*FLOORS, *REFERENCES)] + [(b, h) for b in BACKENDS for h in HEADS]
    for key in order:
        done = [r for r in rows.get((*key, post), []) if r["state"] == "done"]
        if not done:
            continue
        cells = [num(stats([100 * r["metrics"].get(f"epdms/{k}", np.nan) for r in done])[0]) for k in kinds]
        label = key[0] if key[0] in (*FLOORS, *REFERENCES) else f"{key[0]} + {key[1]}"
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return out


def verdict(ok: bool | None) -> str:
    return "pending" if ok is None else ("met" if ok else "**not met**")


def criteria_table(rows, post: str, out_dir: Path, data_s: float,
                   draw_curves: bool = True) -> tuple[list[str], set, set]:
    """The criteria table of one post-processing level: every planner's figures under it, the trained
    rows held against the floors under the same level; each run's loss curves are drawn where
    `draw_curves` (once per run, not per evaluation). Returns (lines, run commits, machines)."""
    floors = {name: stats([100 * r["metrics"]["epdms"] for r in rows[(name, "mlp", post)] if r["state"] == "done"])
              for name in (*FLOORS, *REFERENCES)}
    lines = ["| planner | runs done | EPDMS | PDMS | HC | floor margin | mIoU (prior) | IoU vehicle / centreline "
             "| top-1 agreement (constant) | favourite anchor | wall / run, mean and max (+ data) "
             "| criteria (beat floors by 5, "
             f"std <= 3, mIoU >= 1.5 prior, run + data <= {MAX_WALL_MIN:.0f} min) |", "| --- " * 12 + "|"]
    commits, hosts = set(), set()
    for name in (*FLOORS, *REFERENCES):
        done = [r for r in rows[(name, "mlp", post)] if r["state"] == "done"]
        m, s = floors[name]
        pdms = stats([100 * r["metrics"]["pdms"] for r in done])[0]
        hc = stats([100 * r["metrics"]["hc"] for r in done])[0]
        lines.append(f"| {name} (baseline) | {len(done)}/{len(rows[(name, 'mlp', post)])} | {mean_std(m, s)} | "
                     f"{num(pdms)} | {num(hc)} | | | | | | | |")
    for backend in BACKENDS:
        for head in HEADS:
            recs = rows[(backend, head, post)]
            done = [r for r in recs if r["state"] == "done"]
            for r in done:
                commits.add(r["env"].get("git_commit", "?")[:7])
                hosts.add(r["env"].get("platform", "?"))
                if draw_curves:
                    curve(r, out_dir / f"{backend}-{head}-s{r['seed']}.png")
            e_m, e_s = stats([100 * r["metrics"]["epdms"] for r in done])
            p_m = stats([100 * r["metrics"]["pdms"] for r in done])[0]
            hc_m, hc_s = stats([100 * r["metrics"]["hc"] for r in done])
            diags = [diagnosis(r, out_dir) for r in done]
            miou = stats([100 * r["metrics"].get("miou", np.nan) for r in done])[0]
            prior = stats([100 * d["map"]["prior_miou"] for d in diags if d.get("map")])[0]
            veh = stats([100 * r["metrics"].get("iou/vehicle", 0.0) for r in done])[0]
            cen = stats([100 * r["metrics"].get("iou/centerline", 0.0) for r in done])[0]
            margin = e_m - max(floors[f][0] for f in FLOORS)
            agree = stats([100 * d["anchors"]["top1_agreement"] for d in diags if d.get("anchors")])[0]
            const = stats([100 * d["anchors"]["constant_agreement"] for d in diags if d.get("anchors")])[0]
            fav = stats([100 * d["anchors"]["top_share"] for d in diags if d.get("anchors")])[0]
            walls = [r["status"].get("duration_s") or np.nan for r in done]
            wall, slowest = stats(walls)[0], float(np.max(walls)) if walls else np.nan  # nan: a run lacks its time
            complete = len(done) >= SEEDS
            ok_margin = None if not complete else bool(margin >= MARGIN)
            ok_std = None if not complete else bool(e_s <= MAX_STD)
            ok_map = None if not complete else bool(miou >= PRIOR_RATIO * prior and veh > 0 and cen > 0)
            ok_wall = None if not complete or not np.isfinite(data_s) else bool(  # every run, not the mean
                (slowest + data_s) / 60 <= MAX_WALL_MIN)
            anchors = f"{num(agree, '.0f')} % ({num(const, '.0f')} %)" if head == "cascade" and done else ""
            favourite = f"{num(fav, '.0f')} %" if head == "cascade" and done else ""
            lines.append(
                f"| {backend} + {head} | {len(done)}/{len(recs)} | {mean_std(e_m, e_s)} | {num(p_m)} "
                f"| {mean_std(hc_m, hc_s)} | {num(margin, '+.1f')} | {num(miou)} ({num(prior)}) | {num(veh)} / "
                f"{num(cen)} | {anchors} | {favourite} | {num(wall / 60)} / {num(slowest / 60)} min "
                f"(+ {num(data_s / 60)}) "
                f"| {verdict(ok_margin)}, {verdict(ok_std)}, {verdict(ok_map)}, {verdict(ok_wall)} |")
    return lines, commits, hosts


# What each `evals.postproc` level of the sweep is, as the page's section titles say it
POSTPROC_TITLES = {"none": "Plans as the planners output them (`eval.postproc: null`)",
                   "smooth": "Every plan through the cvxpy smoother (`eval.postproc: smooth`, "
                             "gfexp/postproc/smooth.py), floors included: the same checkpoints, evaluated again"}


def render(sweep, rows, out_dir: Path) -> str:
    data_s = data_wall_s(sweep, out_dir)
    sections, commits, hosts = [], set(), set()
    levels = sweep.axes.get("postproc", ["none"])
    for post in levels:
        lines, c, h = criteria_table(rows, post, out_dir, data_s, draw_curves=post == levels[0])
        commits |= c
        hosts |= h
        sections += [f"## {POSTPROC_TITLES.get(post, post)}", "", *lines, "",
                     "EPDMS per scenario kind (percent, mean over the finished seeds):", "", *per_kind(rows, post), ""]
    from gfexp.data.sources.synthetic import GeneratorConfig

    curves = sorted(p.name for p in out_dir.glob("*.png"))
    data = sweep.runs[0].config["data"]
    test_scenes = data["test_scenes"]
    per_scene = GeneratorConfig.model_fields["samples_per_scene"].default  # the sweeps' data blocks leave it
    return "\n".join([
        "# Do trained planners learn from their sensors? (issue 8)", "",
        f"Sweep `{SWEEP}` (the `small` preset: `sweeps/base/small.yaml`), run by `gfexp run {SWEEP}` with the "
        f"local engine, 2 runs at once with one thread each; this page by `python results/learning.py` from the "
        f"store alone. Test split: {test_scenes} scenes ({test_scenes * per_scene} samples) kept by NAVSIM's "
        "filter (`data.filter`: a constant-velocity planner scoring PDMS above 0.8 drops a scene).", "",
        f"Commit(s) of the runs: {', '.join(sorted(commits)) or '-'}; page and diagnoses rendered at commit "
        f"{head_commit()}; machine: {', '.join(sorted(hosts)) or '-'}, 2 cores, no GPU. Wall time per run as the "
        "store records it, and in brackets the datasets' generation, done once before the sweep by "
        "`python results/learning.py --generate` (results/learning/data.json, 2 processes) and shared by "
        "every run; a run alone would pay both. EPDMS and PDMS in percent, mean ± sample std over the finished "
        "seeds; HC (history comfort, an EPDMS term of weight 2 in 16) the same; floor margin = EPDMS minus the "
        "best of standstill, constant velocity and the ego-status MLP under the same post-processing. "
        f"Every figure is an evaluation by scorer {SCORER_VERSION} (`gfexp.eval.records`).", "",
        *sections,
        "Loss curves (train and validation total loss per epoch): " + (", ".join(
            f"[{c}](learning/{c})" for c in curves) or "none yet"), ""])


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sweep", default=SWEEP)
    parser.add_argument("--store", default=str(ROOT / "results/runs"))
    parser.add_argument("--generate", action="store_true", help="generate the sweep's datasets, timed, and stop")
    args = parser.parse_args()
    out_dir = ROOT / "results" / "learning"
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.generate:
        print(json.dumps(generate_data(args.sweep, out_dir), indent=1))
        return 0
    sweep, rows = load_runs(args.sweep, Path(args.store))
    text = render(sweep, rows, out_dir)
    (ROOT / "results" / "learning.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

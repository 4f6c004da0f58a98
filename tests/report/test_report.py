"""`gfexp report` on a tiny real store: three trained runs and a baseline made by `gfexp run`, a
variant never run, and every figure checked against the numbers it was drawn from.

The store: flatten + mlp (seeds 0 and 1, job train_eval: its latency measured by `gfexp run` after
training, as the table shows it), gaussian + cascade (seed 0, train_eval_cost: latency in the job)
and the standstill baseline, each 2 epochs of one step at the tiny
preset; `wider.yaml` adds a bev variant that is never run. Plans and Gaussians are recomputed here
from the checkpoints, independently of the report, and compared with what its figures hold.
"""

from __future__ import annotations

import base64
import json
import re
import shutil

import numpy as np
import pytest
import torch
import yaml
from matplotlib.collections import PatchCollection
from matplotlib.container import BarContainer

from gfexp.cli import main as cli
from gfexp.config import load_experiment
from gfexp.data.contract import Features
from gfexp.data import open_split
from gfexp.eval.commands import load_planner
from gfexp.eval.records import run_metrics
from gfexp.report.figures import SUBMETRICS
from gfexp.report.page import build_report, read_scene_rows, worst_scenes, write_report
from gfexp.report.table import build_table, render
from gfexp.store import Store
from gfexp.sweep import load_sweep
from gfexp.tracking import read_epoch_curves

GAUSSIAN = {"num_gaussians": 64, "dim": 32, "num_blocks": 2, "num_heads": 4}
CASCADE = {"dim": 32, "ffn_dim": 64, "num_heads": 4, "num_anchors": 4, "ego_layers": 1, "stages": 2}
FIGURES = ("curves", "cost", "submetrics", "failures", "gaussians")


def spec(root, *, wider: bool = False) -> dict:
    variants = {
        "flatten": {"job": "train_eval", "model.fusion": {"name": "flatten", "params": {"dim": 32, "n_layer": 1}},
                    "model.head": {"name": "mlp"}},
        "gaussian": {"model.fusion": {"name": "gaussian", "params": GAUSSIAN},
                     "model.head": {"name": "cascade", "params": CASCADE}},
        "standstill": {"job": "baseline_eval", "planner": {"name": "standstill"}},
    }
    if wider:  # a row whose run never ran
        variants["bev"] = {"model.fusion": {"name": "bev", "params": {"dim": 32, "bev_size": 16}}}
    return {
        "name": "report_test", "store": str(root / "store"),
        "base": {"job": "train_eval_cost",
                 "data": {"preset": "tiny", "train_scenes": 2, "val_scenes": 1, "test_scenes": 2,
                          "root": str(root / "data")},
                 "train": {"epochs": 2, "batch_size": 2, "max_steps_per_epoch": 1, "warmup_epochs": 0}},
        "variants": variants, "seeds": [0, 1],
        "exclude": [{"variant": [v for v in variants if v != "flatten"], "seed": 1}],
        "metrics": [{"name": "epdms", "goal": "max"}],
        "table": {"rows": ["variant"], "metrics": ["epdms"], "extras": ["params_m", "latency_ms"],
                  "scale": {"epdms": 100}, "digits": 1},
    }


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    for name, wide in (("sweep.yaml", False), ("wider.yaml", True)):
        (root / name).write_text(yaml.safe_dump(spec(root, wider=wide), sort_keys=False))
    assert cli(["run", str(root / "sweep.yaml")]) == 0
    return root, load_sweep(root / "wider.yaml"), Store(root / "store")


@pytest.fixture(scope="module")
def built(store):
    root, sweep, st = store
    lines = []
    report = build_report(sweep, st, device="cpu", log=lines.append)
    paths = write_report(report, root / "out")
    return report, paths, lines


def runs_of(sweep, variant):
    return [r for r in sweep.runs if r.axes["variant"] == variant]


def metrics(st, run):
    return json.loads((st.run_dir(run.id) / "metrics.json").read_text())


def test_the_page_has_every_figure_as_a_file_and_embedded_in_the_html(store, built):
    root, sweep, st = store
    report, paths, lines = built
    out = root / "out"
    assert list(report.figures) == list(FIGURES)
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    embedded = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([^"]+)">', page)
    assert len(embedded) == len(FIGURES)
    for name, data in zip(FIGURES, embedded):
        png = (out / "figures" / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG") and base64.b64decode(data) == png  # the very file, inline
        assert f"](figures/{name}.png)" in md
    assert "figures/" not in page.replace('src="data:', "")  # nothing outside the one file
    assert paths[:2] == [out / "report.md", out / "report.html"]
    assert [line for line in lines if line.startswith("report: loading run")]  # progress of the slow part


def test_the_table_is_gfexp_tables_markdown_and_an_html_table(store, built):
    _, sweep, st = store
    root = store[0]
    md, page = (root / "out" / "report.md").read_text(), (root / "out" / "report.html").read_text()
    table = render(build_table(sweep, st), "md")
    assert table.strip() in md
    rows = re.findall(r"<tr>(.*?)</tr>", page)
    cells = [re.findall(r"<t[hd][^>]*>(.*?)</t[hd]>", r) for r in rows]
    assert cells[0] == ["variant", "EPDMS ↑", "Params (M)", "Latency (ms, CPU) ↓", "n"]
    by_row = {c[0]: c for c in cells[1:5]}
    assert set(by_row) == {"flatten", "gaussian", "standstill", "bev"}
    flatten = [metrics(st, r)["epdms"] * 100 for r in runs_of(sweep, "flatten")]
    assert by_row["flatten"][1] == f"{np.mean(flatten):.1f} ± {np.std(flatten, ddof=1):.1f}"
    assert by_row["bev"][1] == "–" and by_row["bev"][-1] == "0/1"


def test_curves_one_panel_per_config_with_each_seeds_train_and_val_loss(store, built):
    _, sweep, st = store
    report, _, _ = built
    fig = report.figures["curves"]
    assert [ax.get_title() for ax in fig.axes] == ["flatten", "gaussian"]
    flatten, gaussian = fig.axes
    assert [line.get_label() for line in flatten.lines] == ["seed 0 train", "seed 0 val", "seed 1 train", "seed 1 val"]
    for k, run in enumerate(runs_of(sweep, "flatten")):
        curves = read_epoch_curves(st.run_dir(run.id))
        history = [json.loads(x) for x in (st.run_dir(run.id) / "train_log.jsonl").read_text().splitlines()]
        train, val = flatten.lines[2 * k], flatten.lines[2 * k + 1]
        assert list(train.get_xdata()) == [1, 2] == sorted(curves.train)
        assert list(train.get_ydata()) == [h["total"] for h in history]  # the epoch means training saw
        assert list(val.get_ydata()) == [h["val_total"] for h in history]
    assert len(gaussian.lines) == 2
    skipped = "\n".join(report.skipped)
    assert "variant=standstill, seed=0 (a baseline planner: nothing is trained)" in skipped
    assert "variant=bev, seed=0 (not started)" in skipped


def test_epdms_against_cost_marks_the_pareto_front(store, built):
    _, sweep, st = store
    report, _, _ = built
    latency, params = report.figures["cost"].axes
    assert latency.get_xlabel() == "Latency (ms, CPU)" and params.get_xlabel() == "Params (M)"
    (g,) = runs_of(sweep, "gaussian")
    (s,) = runs_of(sweep, "standstill")
    gm, sm = metrics(st, g), metrics(st, s)
    # gaussian measured its latency in its job; flatten's are cost records `gfexp run` measured after
    # training, since the table shows latency; the baseline and the bev row that never ran have none
    flat = [metrics(st, r) for r in runs_of(sweep, "flatten")]
    flat_latency = np.mean([run_metrics(st, r)["latency_ms"] for r in runs_of(sweep, "flatten")])
    timed = {"flatten": (flat_latency, 100 * np.mean([m["epdms"] for m in flat])),
             "gaussian": (gm["latency_ms"], 100 * gm["epdms"])}
    fastest_better = {n for n, (c, e) in timed.items()
                      if not any(c2 <= c and e2 >= e and (c2, e2) != (c, e) for c2, e2 in timed.values())}
    (front,) = latency.lines
    drawn = np.array(sorted(zip(front.get_xdata(), front.get_ydata())))
    assert drawn == pytest.approx(np.array(sorted(timed[n] for n in fastest_better)))
    assert "Latency (ms, CPU) of standstill, bev: no EPDMS or no latency_ms" in "\n".join(report.skipped)
    points = {"flatten": (np.mean([m["params_m"] for m in flat]), 100 * np.mean([m["epdms"] for m in flat])),
              "gaussian": (gm["params_m"], 100 * gm["epdms"]), "standstill": (sm["params_m"], 100 * sm["epdms"])}
    on_front = {name for name, (c, e) in points.items()
                if not any(c2 <= c and e2 >= e and (c2, e2) != (c, e) for c2, e2 in points.values())}
    (front,) = params.lines
    drawn = np.array(sorted(zip(front.get_xdata(), front.get_ydata())))
    assert drawn == pytest.approx(np.array(sorted(points[n] for n in on_front)))
    dominated = params.collections[0].get_offsets()
    assert len(dominated) == 3 - len(on_front)
    assert sorted(t.get_text() for t in params.texts) == ["flatten", "gaussian", "standstill"]


def test_submetric_bars_are_the_rows_means(store, built):
    _, sweep, st = store
    report, _, _ = built
    (ax,) = report.figures["submetrics"].axes
    bars = [c for c in ax.containers if isinstance(c, BarContainer)]
    assert [b.get_label() for b in bars] == ["flatten", "gaussian", "standstill"]  # bev: nothing finished
    for b, variant in zip(bars, ["flatten", "gaussian", "standstill"]):
        want = [100 * np.mean([metrics(st, r)[m] for r in runs_of(sweep, variant)]) for m in SUBMETRICS]
        assert [p.get_height() for p in b.patches] == pytest.approx(want)
    assert [t.get_text() for t in ax.get_xticklabels()] == [m.upper() for m in SUBMETRICS]


def _planner(st, run):
    cfg = load_experiment(run.config)
    ds = open_split(cfg.data, "test")
    return ds, load_planner(cfg.model, st.run_dir(run.id) / "checkpoint.pt", ds.preset, torch.device("cpu"))


def test_failure_mining_draws_the_worst_scenes_with_the_runs_own_plan(store, built):
    _, sweep, st = store
    report, _, _ = built
    mean = {v: np.mean([metrics(st, r)["epdms"] for r in runs_of(sweep, v)]) for v in ("flatten", "gaussian")}
    best = max(mean, key=mean.get)  # the best row with a checkpoint: standstill has none
    run = runs_of(sweep, best)[0]
    assert f"Run `{run.id}`" in "\n".join(report.lines)
    scenes = read_scene_rows(st.run_dir(run.id) / "scenes.csv")
    expected = [(m, r["token"]) for m in SUBMETRICS for r in worst_scenes(scenes, m, 2)]
    axes = report.figures["failures"].axes
    assert len(axes) == len(expected) > 0
    ds, planner = _planner(st, run)
    for ax, (metric, token) in zip(axes, expected):
        assert ax.get_title().startswith(f"{token} (")
        assert f"{metric.upper()} " in ax.get_title()
        lines = {line.get_label(): line for line in ax.lines}
        feats, targs = ds[ds.index_of(token)]
        with torch.no_grad():
            plan = planner(Features.collate([feats]), build_map=False).trajectory[0].double().numpy()
        # plotted as (y, x) from the ego's origin: horizontal y, vertical x
        assert lines["plan"].get_xdata()[1:] == pytest.approx(plan[:, 1], abs=1e-5)
        assert lines["plan"].get_ydata()[1:] == pytest.approx(plan[:, 0], abs=1e-5)
        assert lines["expert"].get_ydata()[1:] == pytest.approx(targs.trajectory[:, 0].numpy())


def test_gaussians_after_every_block_of_the_gaussian_run(store, built):
    _, sweep, st = store
    report, _, _ = built
    (run,) = runs_of(sweep, "gaussian")
    axes = report.figures["gaussians"].axes
    assert [ax.get_title() for ax in axes] == ["initialisation (64 Gaussians)", "after block 1 (64 Gaussians)",
                                               "after block 2 (64 Gaussians)"]
    ds, planner = _planner(st, run)
    caught = {}
    hook = planner.fusion.register_forward_hook(lambda m, a, out: caught.update(scene=out))
    with torch.no_grad():
        planner(Features.collate([ds[0][0]]), build_map=True)
    hook.remove()
    means = caught["scene"].extras["gaussians/means"][0].numpy()  # [blocks + 1, P, 2]
    for ax, block in zip(axes, means):
        (coll,) = [c for c in ax.collections if isinstance(c, PatchCollection)]
        assert len(coll.get_paths()) == 64
        assert len(ax.images) == 1  # the BEV target underneath
        # the patches' paths are in data coordinates, (y, x): a symmetric ellipse's box is centred on its mean
        centres = np.array([[(e.x0 + e.x1) / 2, (e.y0 + e.y1) / 2] for e in map(lambda p: p.get_extents(),
                                                                                  coll.get_paths())])
        assert centres == pytest.approx(block[:, ::-1], abs=1e-4)
    assert not np.allclose(means[0], means[-1])  # the blocks moved the Gaussians: panels differ


def test_the_command_writes_the_page_and_says_what_it_left_out(store, tmp_path, capsys):
    root, _, _ = store
    assert cli(["report", str(root / "wider.yaml"), "-o", str(tmp_path / "page"), "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "report: loading run" in out and "report: planning" in out
    assert "report: left out curves of variant=standstill" in out
    assert f"wrote {tmp_path / 'page' / 'report.md'} and {tmp_path / 'page' / 'report.html'} (5 figure(s))" in out
    assert sorted(p.name for p in (tmp_path / "page" / "figures").iterdir()) == sorted(f"{f}.png" for f in FIGURES)


def test_run_picks_whose_failures_are_drawn(store, tmp_path, capsys):
    root, sweep, _ = store
    second = runs_of(sweep, "flatten")[1]
    assert cli(["report", str(root / "wider.yaml"), "-o", str(tmp_path / "p"), "--run", second.id,
                "--device", "cpu", "--worst", "1"]) == 0
    md = (tmp_path / "p" / "report.md").read_text()
    assert f"Run `{second.id}` (variant=flatten, seed=1), chosen with --run" in md
    assert "the 1 lowest-scoring" in md


def test_missing_pieces_are_left_out_with_a_reason(store, built, tmp_path, capsys):
    """A sweep of the flatten runs alone, no table block: no table, no Gaussians, still a page."""
    root, _, _ = store
    s = spec(root)
    s["variants"] = {"flatten": s["variants"]["flatten"]}
    s.pop("exclude"), s.pop("table")
    (tmp_path / "flat.yaml").write_text(yaml.safe_dump(s))
    shutil.copytree(root / "out", tmp_path / "p")  # over the full page: its Gaussians must not linger
    assert cli(["report", str(tmp_path / "flat.yaml"), "-o", str(tmp_path / "p"), "--device", "cpu"]) == 0
    md = (tmp_path / "p" / "report.md").read_text()
    assert "*Left out: the table: " in md and "has no `table:` block" in md
    assert "*Left out: the Gaussians: no run of this sweep uses the gaussian fusion backend.*" in md
    assert "figures/curves.png" in md and "figures/gaussians.png" not in md
    assert (tmp_path / "p" / "figures" / "curves.png").is_file()
    assert not (tmp_path / "p" / "figures" / "gaussians.png").exists()
    # the flatten runs' latency is the cost record the full sweep's `gfexp run` measured
    assert "figures/cost.png" in md and "Latency (ms, CPU) of flatten" not in md


@pytest.mark.parametrize("argv, key, allowed", [
    (["--run", "0123456789abcdef"], "--run", "not a run of this sweep"),
    (["--worst", "0"], "--worst", "allowed: 1..8"),
])
def test_bad_flags_exit_2_naming_the_flag_and_write_nothing(store, tmp_path, capsys, argv, key, allowed):
    root, sweep, _ = store
    assert cli(["report", str(root / "wider.yaml"), "-o", str(tmp_path / "p"), *argv]) == 2
    err = capsys.readouterr().err
    assert f"key '{key}'" in err and allowed in err
    if key == "--run":  # the allowed values are the finished, checkpointed runs
        assert all(r.id in err for r in runs_of(sweep, "flatten") + runs_of(sweep, "gaussian"))
        assert runs_of(sweep, "standstill")[0].id not in err
    assert not (tmp_path / "p" / "report.md").exists()


def test_an_output_that_is_a_file_is_refused_before_any_work(store, tmp_path, capsys):
    root, _, _ = store
    (tmp_path / "f").write_text("x")
    assert cli(["report", str(root / "wider.yaml"), "-o", str(tmp_path / "f")]) == 2
    captured = capsys.readouterr()
    assert "key '-o'" in captured.err and "not a folder" in captured.err
    assert "report:" not in captured.out


def test_failure_mining_of_an_evals_row_reads_its_record_and_draws_the_post_processed_plan(store, tmp_path):
    """A row of an `evals:` axis (smoothing): its scenes.csv is the record's, its plans the smoothed ones."""
    from gfexp.postproc.base import build_postproc
    from gfexp.report.mining import Models, failure_section
    from gfexp.report.page import Cells, Report

    root, _, st = store
    s = spec(root)
    s["variants"] = {"gaussian": s["variants"]["gaussian"]}
    s.pop("exclude")
    s["seeds"] = [0]
    s["evals"] = {"postproc": {"eval.postproc": [None, "smooth"], "labels": ["none", "smooth"]}}
    s["table"]["rows"] = ["variant", "postproc"]
    (tmp_path / "evals.yaml").write_text(yaml.safe_dump(s))
    assert cli(["run", str(tmp_path / "evals.yaml")]) == 0  # trained already: evaluates the smoothing only
    sweep = load_sweep(tmp_path / "evals.yaml")
    (smooth,) = [r for r in sweep.evaluated if r.axes["postproc"] == "smooth"]
    report = Report("t")
    assert failure_section(report, st, Cells(sweep, st), smooth, 1, Models(st, device="cpu", log=print)) == smooth
    (record,) = (st.run_dir(smooth.id) / "eval").iterdir()
    assert f"its evaluation record `eval/{record.name}`" in "\n".join(report.lines)
    scenes = read_scene_rows(record / "scenes.csv")
    expected = [r["token"] for m in SUBMETRICS for r in worst_scenes(scenes, m, 1)]
    ds, planner = _planner(st, smooth)
    smoother = build_postproc("smooth")
    for ax, token in zip(report.figures["failures"].axes, expected, strict=True):
        feats, _ = ds[ds.index_of(token)]
        batch = Features.collate([feats])
        with torch.no_grad():
            plan = smoother(planner(batch, build_map=False).trajectory, batch.status)[0].double().numpy()
        line = next(line for line in ax.lines if line.get_label() == "plan")
        assert line.get_ydata()[1:] == pytest.approx(plan[:, 0], abs=1e-4)
        assert line.get_xdata()[1:] == pytest.approx(plan[:, 1], abs=1e-4)

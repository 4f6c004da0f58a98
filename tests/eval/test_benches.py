"""The eval benchmarks run and print the bench convention (no timing assertions)."""

import json
from pathlib import Path

import pytest
import yaml

from gfexp.cli import main as cli
from gfexp.data.contract import PRESETS


def _figures(capsys, *argv) -> dict:
    assert cli(["bench", *argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    return {f["name"]: f for f in out["figures"]}


def test_bench_score(capsys):
    figs = _figures(capsys, "score", "--seeds", "1", "--repeat", "1")
    assert figs["score/scenes_per_s"]["value"] > 0 and figs["score/scenes_per_s"]["unit"] == "scenes/s/core"


def test_bench_flops_and_latency_tiny(capsys):
    figs = _figures(capsys, "flops", "--preset", "tiny", "--backends", "bev,gaussian")
    assert figs["flops/bev"]["value"] == 2 * figs["macs/bev"]["value"]
    assert figs["macs_ratio/gaussian_vs_bev"]["value"] == figs["macs/gaussian"]["value"] / figs["macs/bev"]["value"]
    figs = _figures(capsys, "latency", "--preset", "tiny", "--backends", "flatten,gaussian", "--runs", "2",
                    "--warmup", "0", "--device", "cpu", "--gemm-size", "64")
    note = figs["latency_ms/flatten"]["note"]
    assert figs["latency_ms/flatten"]["value"] > 0 and "CPU" in note and "1 thread" in note
    loaded = figs["machine/under_load"]["value"]
    assert loaded in (0.0, 1.0) and ("measured under load" in note) == (loaded == 1.0)
    assert figs["machine/others_cores"]["value"] >= 0
    from gfexp.eval.latency import available_cores

    n = available_cores()
    if n > 1:  # pinned to every core too, under names of their own
        assert f"{n} threads" in figs[f"latency_ms/flatten/threads_{n}"]["note"]
        assert f"machine/under_load/threads_{n}" in figs
    for name in ("latency/flatten/vs_floor", "latency/gaussian/vs_floor", "latency/gaussian/vs_flatten",
                 "machine/gemm_gflops_fp32", "machine/gemm_gflops_bf16"):
        assert figs[name]["value"] > 0, name
    assert "latency/flatten/vs_flatten" not in figs
    ratio = figs["latency_ms/gaussian"]["value"] / figs["latency_ms/flatten"]["value"]
    assert figs["latency/gaussian/vs_flatten"]["value"] == pytest.approx(ratio)


def test_bench_train_tiny(capsys):
    """Structure and names only: one warm-up and one timed step of the unit tests' widths."""
    assert cli(["bench", "train", "--preset", "tiny", "--widths", "tiny", "--batch", "2", "--steps", "1",
                "--warmup", "1", "--threads", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["bench"] == "train" and "cpu_flags" in out["machine"]
    figs = {f["name"]: f for f in out["figures"]}
    for backend in ("flatten", "bev", "gaussian"):
        for fig in ("samples_per_s", "samples_per_s_bf16", "bf16_loss_rel_diff"):
            assert figs[f"train/{backend}/{fig}"]["value"] >= 0, (backend, fig)
        assert figs[f"train/{backend}/samples_per_s"]["value"] > 0
        assert figs[f"train/{backend}/samples_per_s_bf16"]["value"] > 0
        assert "widths tiny" in figs[f"train/{backend}/samples_per_s"]["note"]
    for backend in ("bev", "gaussian"):
        assert figs[f"train/{backend}/vs_flatten"]["value"] > 0
    assert "train/flatten/vs_flatten" not in figs
    assert figs["train/gaussian/bf16_loss_rel_diff"]["value"] < 0.05  # the same weights and batch


def test_bench_train_options(capsys):
    assert cli(["bench", "train", "--preset", "nope"]) == 2
    err = capsys.readouterr().err
    assert "--preset" in err and all(name in err for name in PRESETS)
    assert cli(["bench", "train", "--head", "nope"]) == 2
    assert cli(["bench", "train", "--widths", "huge"]) == 2
    assert cli(["bench", "train", "--backends", "flatten", "--widths", "tiny", "--steps", "1", "--warmup", "1",
                "--batch", "1", "--no-bf16", "--head", "mlp"]) == 0
    table = capsys.readouterr().out
    assert "train/flatten/samples_per_s" in table and "bf16" not in table


def test_bench_train_smoke_widths_follow_the_smoke_sweep():
    """The bench's default tiny widths are sweeps/smoke.yaml's; a change there must reach the bench."""
    from gfexp.bench.train import SMOKE_FUSION, SMOKE_HEAD

    sweep = yaml.safe_load((Path(__file__).parents[2] / "sweeps" / "smoke.yaml").read_text())
    fusion = {name: v["model.fusion"]["params"] for name, v in sweep["variants"].items()}
    assert fusion == SMOKE_FUSION
    heads = {h["name"]: h.get("params", {}) for h in sweep["zip"]["head"]["model.head"]}
    assert heads == SMOKE_HEAD


def test_bench_train_small_widths_are_the_small_sweeps_models():
    """`--widths small` (the default at `--preset small`) times the models the small sweeps train:
    Table 6's small rows (mlp head), and the base's cascade head under the other backends."""
    from gfexp.bench.train import planner_config, resolve_widths
    from gfexp.models.config import PlannerConfig
    from gfexp.sweep import load_sweep

    assert resolve_widths("auto", "small") == "small" and resolve_widths("auto", "tiny") == "smoke"
    sweeps = Path(__file__).parents[2] / "sweeps"
    table6 = load_sweep(sweeps / "small" / "table6_fusion.yaml")
    for run in (r for r in table6.runs if r.axes["seed"] == "0"):
        want = PlannerConfig.model_validate(run.config["model"])
        assert planner_config(run.axes["variant"], "mlp", "small") == want, run.axes
    bev = planner_config("bev", "cascade", "small")
    assert bev.fusion.params["bev_size"] == 20 and bev.head.params["num_anchors"] == 20
    base = yaml.safe_load((sweeps / "base" / "small.yaml").read_text())
    assert bev.map_params == base["model"]["map_params"] and bev.map_params["lidar_refine"] == 64
    assert bev.image_backbone.params["width"] == 16


def test_bench_closed_loop(capsys):
    figs = _figures(capsys, "closed_loop", "--routes", "easy")
    rate = figs["closed_loop/sim_s_per_wall_s"]
    assert rate["unit"] == "sim s/s/core" and rate["value"] >= 1.0  # the aim at the tiny preset
    assert figs["closed_loop/sim_s"]["value"] > 10.0 and "easy" in rate["note"]
    assert cli(["bench", "closed_loop", "--routes", "nope"]) == 2


def test_bench_orchestration_overhead_runs_its_sweep(tmp_path):
    """The overhead bench builds its sweep from a dict, which has no file stem to name it: it broke
    when sweep names became required (`gfexp bench orchestration` exited 2)."""
    from gfexp.bench.orchestration import overhead_per_run

    assert overhead_per_run(2, 0.01, tmp_path / "store") > 0

"""The eval benchmarks run and print the bench convention (no timing assertions)."""

import json

from gfexp.cli import main as cli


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
    figs = _figures(capsys, "latency", "--preset", "tiny", "--backends", "flatten", "--runs", "2",
                    "--warmup", "0", "--device", "cpu")
    assert figs["latency_ms/flatten"]["value"] > 0 and "threads" in figs["latency_ms/flatten"]["note"]

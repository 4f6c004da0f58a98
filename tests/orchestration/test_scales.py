"""Every paper table at both scales: sweeps/<table>.yaml (paper) and sweeps/small/<table>.yaml
(small, extending it and sweeps/scales/small.yaml). Both validate (dry run); the small rows are the
paper's rows with the same switches at smaller widths; rows that are runs of learning_small have its
run ids, so they are trained once."""

from __future__ import annotations

from pathlib import Path

import pytest

from gfexp.cli import main as cli
from gfexp.registry import FUSION, HEAD
from gfexp.sweep import load_sweep

SWEEPS = Path(__file__).parents[2] / "sweeps"
TABLES = ["table1_pdms", "table2_epdms", "table3_closed_loop", "table4_ablation", "table6_fusion",
          "appendix_c_gaussians", "appendix_c_blocks", "appendix_c_stages", "postproc_smooth"]
# Runs at the small scale: rows x seeds (Appendix C: one seed)
SMALL_RUNS = {"table1_pdms": 24, "table2_epdms": 24, "table3_closed_loop": 24, "table4_ablation": 18,
              "table6_fusion": 9, "appendix_c_gaussians": 3, "appendix_c_blocks": 3, "appendix_c_stages": 3,
              "postproc_smooth": 6}  # trained runs: its post-processor is an `evals` axis
# (table, row) -> learning_small's (variant, head): the same run, seed for seed
SHARED = {
    ("table4_ablation", "transfuser"): ("flatten", "mlp"),
    ("table4_ablation", "gaussian_explicit_implicit"): ("gaussian", "mlp"),
    ("table4_ablation", "gaussian_full"): ("gaussian", "cascade"),
    ("table1_pdms", "transfuser"): ("flatten", "mlp"),
    ("table1_pdms", "flatten_cascade"): ("flatten", "cascade"),
    ("table1_pdms", "gaussianfusion"): ("gaussian", "cascade"),
    ("table2_epdms", "gaussianfusion"): ("gaussian", "cascade"),
    ("appendix_c_gaussians", "128"): ("gaussian", "cascade"),
    ("appendix_c_blocks", "4"): ("gaussian", "cascade"),
    ("appendix_c_stages", "2"): ("gaussian", "cascade"),
    ("postproc_smooth", "none / transfuser"): ("flatten", "mlp"),
    ("postproc_smooth", "smooth / transfuser"): ("flatten", "mlp"),  # the same runs, smoothed
    ("postproc_smooth", "none / gaussianfusion"): ("gaussian", "cascade"),
}


def small(table: str):
    return load_sweep(SWEEPS / "small" / f"{table}.yaml")


def paper(table: str):
    return load_sweep(SWEEPS / f"{table}.yaml")


def row(run, sweep) -> str:
    spec = sweep.spec.table
    axes = spec.rows + spec.columns
    return " / ".join(run.axes[a] for a in axes)


def by_row(sweep, seed="0") -> dict:
    """Row label (paper rows under their paper label) -> the seed's resolved config, with the
    evaluation an `evals` axis gives it."""
    alias = sweep.spec.table.paper_rows
    return {alias.get(row(r, sweep), row(r, sweep)): {**r.config, "eval": r.evaluation or r.config["eval"]}
            for r in sweep.evaluated if r.axes["seed"] == seed}


def test_every_small_sweep_is_a_paper_table_at_the_small_scale():
    assert sorted(p.stem for p in (SWEEPS / "small").glob("*.yaml")) == sorted(TABLES)
    names = [small(t).name for t in TABLES] + [paper(t).name for t in TABLES]
    assert len(set(names)) == len(names), "each sweep freezes its own run list in the store"
    for table in TABLES:
        assert small(table).spec.extends == [f"../{table}.yaml", "../scales/small.yaml"]


@pytest.mark.parametrize("scale", ["paper", "small"])
@pytest.mark.parametrize("table", TABLES)
def test_every_table_validates_at_both_scales(table, scale, tmp_path, capsys):
    path = SWEEPS / f"{table}.yaml" if scale == "paper" else SWEEPS / "small" / f"{table}.yaml"
    assert cli(["run", str(path), "--dry-run", "--store", str(tmp_path / "store")]) == 0
    out = capsys.readouterr().out
    count = len(paper(table).runs) if scale == "paper" else SMALL_RUNS[table]
    assert f"{count} runs" in out.splitlines()[0] and f"{count} new" in out
    assert not (tmp_path / "store").exists()


def switches(cfg: dict) -> dict:
    """What a row switches: components, branches, stages, heads, job, planner, post-processing
    (each component's params with its defaults, so an unset `explicit` reads as its default)."""
    model = cfg["model"]
    fusion = FUSION.get(model["fusion"]["name"]).Params.model_validate(model["fusion"]["params"])
    head = HEAD.get(model["head"]["name"]).Params.model_validate(model["head"]["params"])
    out = {"job": cfg["job"], "planner": (cfg.get("planner") or {}).get("name"),
           "postproc": cfg["eval"]["postproc"], "fusion": model["fusion"]["name"],
           "head": model["head"]["name"], "agent_head": model["agent_head"], "map_head": model["map_head"]}
    for key in ("explicit", "implicit", "num_blocks"):
        out[key] = getattr(fusion, key, None)
    for key in ("stages", "num_anchors"):
        out[key] = getattr(head, key, None)
    return out


@pytest.mark.parametrize("table", TABLES)
def test_small_rows_switch_what_the_paper_rows_switch(table):
    ours, theirs = by_row(small(table)), by_row(paper(table))
    assert ours.keys() == theirs.keys()
    for label in ours:
        assert switches(ours[label]) == switches(theirs[label]), label


def test_gaussian_counts_keep_the_papers_ratios():
    ours, theirs = by_row(small("appendix_c_gaussians")), by_row(paper("appendix_c_gaussians"))
    count = {k: c["model"]["fusion"]["params"]["num_gaussians"] for k, c in ours.items()}
    assert count == {"256": 64, "512": 128, "768": 192}
    assert {k: theirs[k]["model"]["fusion"]["params"]["num_gaussians"] / n for k, n in count.items()} == \
        {"256": 4.0, "512": 4.0, "768": 4.0}


@pytest.mark.parametrize("table", TABLES)
def test_every_small_trained_row_has_the_small_widths(table):
    """The pitfall component_params fixes: a row naming a component (model.head: {name: mlp}) would
    otherwise get that component's paper-sized defaults, and the small data preset everywhere."""
    for label, cfg in by_row(small(table)).items():
        model = cfg["model"]
        assert cfg["data"]["preset"] == "small" and model["image_backbone"]["name"] == "tiny_cnn"
        if cfg["job"] == "baseline_eval":
            continue
        assert (model["fusion"]["params"]["dim"], model["head"]["params"]["dim"]) == (64, 64), label
        if model["agent_head"]:
            assert model["agent_params"]["dim"] == 64, label


def test_rows_of_learning_small_have_its_run_ids_seed_for_seed():
    learning = load_sweep(SWEEPS / "learning_small.yaml")
    ids = {(r.axes["variant"], r.axes["head"], r.axes["seed"]): r.id for r in learning.runs}
    for (table, label), (variant, head) in SHARED.items():
        sweep = small(table)
        runs = [r for r in sweep.evaluated if row(r, sweep) == label]
        assert runs, (table, label)
        assert [r.id for r in runs] == [ids[(variant, head, r.axes["seed"])] for r in runs], (table, label)


def test_table6_rows_are_learning_smalls_runs():
    """Table 6's cost columns are measured after training (gfexp.eval.cost), so its rows train nothing
    that learning_small does not."""
    learning = {(r.axes["variant"], r.axes["head"], r.axes["seed"]): r.id for r in load_sweep(
        SWEEPS / "learning_small.yaml").runs}
    runs = small("table6_fusion").runs
    assert len(runs) == 9
    for run in runs:
        assert run.id == learning[(run.axes["variant"], "mlp", run.axes["seed"])]


def test_tables_1_and_2_are_one_set_of_runs_at_each_scale():
    for load in (small, paper):
        assert [r.id for r in load("table1_pdms").runs] == [r.id for r in load("table2_epdms").runs]

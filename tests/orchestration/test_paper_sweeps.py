"""Every committed sweep validates (all its runs, components and paper-number tables) and expands
to the runs the paper's tables have."""

from pathlib import Path

import pytest

from gfexp.report.table import paper_numbers
from gfexp.sweep import load_sweep

SWEEPS = sorted((Path(__file__).parents[2] / "sweeps").glob("*.yaml"))
RUNS = {"smoke": 6, "smoke_postproc": 6, "table4_ablation": 18, "table6_fusion": 9, "appendix_c_gaussians": 9,
        "appendix_c_blocks": 9, "appendix_c_stages": 9, "baselines": 5,
        "learning_small": 33, "table1_pdms": 24, "table2_epdms": 24, "postproc_smooth": 6,
        "appendix_official": 15, "table3_closed_loop": 24, "head_scorer": 12,
        "cascade_cls_weight_small": 2, "cascade_traj_weight_small": 4, "mlp_traj_weight_small": 2, "map_class_balance_small": 4,
        "map_lidar_refine_small": 8, "map_refine_seeds_small": 8, "mlp_status_rollout_small": 9,
        "gaussian_mlp_small": 4, "gaussian_implicit_keys_small": 3,
        "head_epochs_small": 6, "gaussian_head_epochs_small": 6}
# Rows of ours the paper has no number for (the baseline planners, our nearest to DiffusionDrive)
# and the paper's rows we do not have (DiffusionDrive: no diffusion head here)
NOT_IN_PAPER = {"standstill", "constant_velocity", "ego_mlp", "pdm_closed", "expert", "flatten_cascade"}
NOT_OURS = {"diffusiondrive", "tcp", "vad", "uniad", "thinktwice", "drivetransformer", "driveadapter",
            "pdm_lite", "ad_mlp"}  # Bench2Drive rows: pdm_lite and ad_mlp stand beside pdm_closed / ego_mlp


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_sweep_validates_and_expands(path):
    sweep = load_sweep(path)
    assert len(sweep.runs) == RUNS[path.stem]
    assert len({run.id for run in sweep.runs}) == len(sweep.runs)
    table = sweep.spec.table
    if table is not None and table.paper is not None:
        paper = paper_numbers(table.paper, str(path))
        labels = {run.axes[table.rows[0]] for run in sweep.runs}
        assert labels - NOT_IN_PAPER == set(map(str, paper)) - NOT_OURS, "the paper's numbers beside each row"


def test_table4_rows_switch_what_the_paper_says():
    sweep = load_sweep(SWEEPS[0].parent / "table4_ablation.yaml")
    models = {r.axes["variant"]: r.config["model"] for r in sweep.runs if str(r.axes["seed"]) == "0"}
    assert models["transfuser"]["fusion"]["name"] == "flatten" and models["transfuser"]["head"]["name"] == "mlp"
    full = models["gaussian_full"]
    assert (full["fusion"]["name"], full["head"]["name"], full["agent_head"]) == ("gaussian", "cascade", False)
    assert full["fusion"]["params"]["implicit"] is True and full["head"]["params"]["stages"] == 2
    assert models["gaussian_explicit_cascade"]["fusion"]["params"]["implicit"] is False
    assert models["gaussian_explicit_implicit"]["head"]["name"] == "mlp"
    assert models["gaussian_full_agent"]["agent_head"] is True


def test_the_postproc_sweep_evaluates_the_smoke_runs_without_training_new_ones():
    smoke, post = (load_sweep(SWEEPS[0].parent / f"{n}.yaml") for n in ("smoke", "smoke_postproc"))
    assert [r.id for r in post.runs] == [r.id for r in smoke.runs]
    assert [r.axes["postproc"] for r in post.evaluated[:2]] == ["none", "smooth"]
    assert [None if r.evaluation is None else r.evaluation["postproc"] for r in post.evaluated[:2]] == \
        [None, "smooth"]


def test_head_scorer_shares_the_mlp_and_cascade_runs_of_learning_small():
    heads, learning = (load_sweep(SWEEPS[0].parent / f"{n}.yaml") for n in ("head_scorer", "learning_small"))
    shared = {r.id for r in learning.runs if r.axes.get("variant") == "gaussian"}
    assert {r.id for r in heads.runs if r.axes["head"] in ("mlp", "cascade")} == shared
    scorer = [r.config["model"]["head"]["params"]["proposals"] for r in heads.runs if r.config["model"]["head"]["name"] == "scorer"]
    assert sorted(set(scorer)) == ["refined", "vocabulary"] and len(scorer) == 6


def test_the_seed_sweep_repeats_the_refine_pilots_rows():
    """Seeds 1 and 2 of map_refine_seeds_small are map_lidar_refine_small's seed-0 mlp and tw 0.3 rows."""
    pilot, seeds = (load_sweep(SWEEPS[0].parent / f"{n}.yaml") for n in ("map_lidar_refine_small",
                                                                           "map_refine_seeds_small"))

    def without_seed(run):
        return {k: v for k, v in run.config.items() if k not in ("seed", "train", "name")}, run.config["train"] | {"seed": None}

    rows = [without_seed(r) for r in pilot.runs if r.axes["head"] in ("cascade_tw0.3", "mlp")]
    assert len(rows) == 4 and all(without_seed(r) in rows for r in seeds.runs)
    assert {str(r.axes["seed"]) for r in seeds.runs} == {"1", "2"}

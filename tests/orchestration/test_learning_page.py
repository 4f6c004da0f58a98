"""results/learning.py's criteria table on hand-built run records: each post-processing level holds
the trained rows against the floors evaluated at the same level, and every criterion turns on its
own threshold (margin 5 over the best floor, std <= 3, mIoU >= 1.5 x the prior with vehicles and
centrelines seen, run + data <= 20 min)."""

from __future__ import annotations

import importlib.util
import json
import sys
from collections import defaultdict
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[2] / "results" / "learning.py"


@pytest.fixture(scope="module")
def learning():
    spec = importlib.util.spec_from_file_location("learning_page", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["learning_page"] = module
    spec.loader.exec_module(module)
    return module


def record(run_id: str, seed: int, epdms: float, tmp: Path, *, miou=0.7, wall_s=600.0) -> dict:
    return {"id": run_id, "seed": seed, "state": "done", "axes": {}, "dir": tmp / run_id,  # no curves there
            "status": {"duration_s": wall_s}, "env": {"git_commit": "abcdef0", "platform": "test"},
            "metrics": {"epdms": epdms, "pdms": epdms, "hc": 0.5, "miou": miou,
                        "iou/vehicle": 0.5, "iou/centerline": 0.7}}


def write_diagnosis(tmp: Path, run_id: str, prior: float) -> None:
    (tmp / f"diagnose-{run_id}.json").write_text(json.dumps({"map": {"prior_miou": prior}}))


def rows_for(learning, tmp: Path, floor_epdms: dict, trained: dict) -> dict:
    """floor_epdms: {(name, post): value}; trained: {(backend, head, post): [epdms per seed]}."""
    rows = defaultdict(list)
    for name in (*learning.FLOORS, *learning.REFERENCES):
        for post in ("none", "smooth"):
            value = floor_epdms.get((name, post), 0.1)
            rows[(name, "mlp", post)] = [record(f"{name}-{post}-{s}", s, value, tmp) for s in range(3)]
    for (backend, head, post), scores in trained.items():
        for s, value in enumerate(scores):
            run_id = f"{backend}-{head}-{s}"  # one run, two evaluations: one diagnosis
            write_diagnosis(tmp, run_id, prior=0.4)
            rows[(backend, head, post)].append(record(run_id, s, value, tmp))
    return rows


def row_of(lines: list[str], label: str) -> list[str]:
    (line,) = [x for x in lines if x.startswith(f"| {label} |")]
    return [cell.strip() for cell in line.strip("|").split("|")]


def test_each_level_is_held_against_its_own_floors(learning, tmp_path):
    floors = {("ego_mlp", "none"): 0.70, ("ego_mlp", "smooth"): 0.76}
    trained = {("flatten", "mlp", "none"): [0.80, 0.80, 0.80], ("flatten", "mlp", "smooth"): [0.80, 0.80, 0.80]}
    rows = rows_for(learning, tmp_path, floors, trained)
    raw, _, _ = learning.criteria_table(rows, "none", tmp_path, data_s=60.0)
    smooth, _, _ = learning.criteria_table(rows, "smooth", tmp_path, data_s=60.0)
    assert row_of(raw, "flatten + mlp")[5] == "+10.0" and row_of(smooth, "flatten + mlp")[5] == "+4.0"
    assert row_of(raw, "flatten + mlp")[-1].startswith("met,")
    assert row_of(smooth, "flatten + mlp")[-1].startswith("**not met**,")


def test_std_map_and_wall_criteria(learning, tmp_path):
    trained = {("bev", "cascade", "none"): [0.89, 0.85, 0.87]}  # std 2.0
    rows = rows_for(learning, tmp_path, {}, trained)
    for rec in rows[("bev", "cascade", "none")]:
        rec["metrics"]["miou"] = 0.59  # 1.5 x 0.4 = 0.60
    lines, commits, _ = learning.criteria_table(rows, "none", tmp_path, data_s=60.0)
    cells = row_of(lines, "bev + cascade")
    assert cells[2] == "87.0 ± 2.0" and cells[6] == "59.0 (40.0)"
    assert cells[-1] == "met, met, **not met**, met"
    assert commits == {"abcdef0"}
    # one run of 19.5 min + 1 min of data breaks the budget though the mean (13.2 min) does not
    rows[("bev", "cascade", "none")][0]["status"]["duration_s"] = 19.5 * 60
    cells = row_of(learning.criteria_table(rows, "none", tmp_path, data_s=60.0)[0], "bev + cascade")
    assert cells[10] == "13.2 / 19.5 min (+ 1.0)" and cells[-1].endswith(", **not met**")
    rows[("bev", "cascade", "none")].pop()  # 2 of 3 seeds: every verdict waits
    lines, _, _ = learning.criteria_table(rows, "none", tmp_path, data_s=60.0)
    assert row_of(lines, "bev + cascade")[-1] == "pending, pending, pending, pending"

"""Tables from a hand-made store: mean ± std over seeds with n, best in bold, paper numbers beside,
readable headers (arrows, units, the device of a latency) in every format.

Each run's scenes.csv holds its score on every one of three scenes, so the paired bootstrap that
decides bold sees only seed spread (tests/orchestration/test_significance.py varies scenes)."""

from __future__ import annotations

import pytest

from gfexp.cli import main as cli
from gfexp.errors import UserError
from gfexp.report.table import build_table, render
from gfexp.io import write_atomic, write_json
from gfexp.store import Store
from gfexp.sweep import load_sweep

SPEC = {
    "imports": ["orch_jobs"],
    "base": {"job": "echo"},
    "grid": {"model.head.name": ["mlp", "cascade"]},
    "variants": {"flatten": {"model.fusion.name": "flatten"}, "gaussian": {"model.fusion.name": "gaussian"}},
    "seeds": [0, 1],
    "metrics": [{"name": "epdms", "goal": "max"}, {"name": "collisions", "goal": "min"}],
    "table": {"rows": ["variant"], "columns": ["model.head.name"], "metrics": ["epdms", "collisions"],
              "extras": ["params_m", "latency_ms"], "digits": 1,
              # flatten's paper EPDMS beats every number of ours: bold by our ranking would show it
              "paper": {"gaussian": {"epdms": 85.0, "params_m": 51.6}, "flatten": {"epdms": 99.0}}},
}
# Hand-made results: (variant, head, seed) -> (epdms, collisions); params_m 50 for flatten, 40 else;
# latency_ms 10 + seed.
RESULTS = {
    ("flatten", "mlp", "0"): (80.0, 3.0), ("flatten", "mlp", "1"): (82.0, 5.0),
    ("flatten", "cascade", "0"): (83.0, 2.0), ("flatten", "cascade", "1"): (84.0, 2.0),
    ("gaussian", "mlp", "0"): (84.0, 1.0), ("gaussian", "mlp", "1"): (86.0, 1.0),
    ("gaussian", "cascade", "0"): (85.5, 4.0),  # seed 1 of this cell failed: n = 1
}


@pytest.fixture
def filled(write_sweep, tmp_path):
    path = write_sweep(SPEC)
    sweep, store = load_sweep(path), Store(tmp_path / "store")
    for run in sweep.runs:
        store.prepare(run.id, run.config)
        key = (run.axes["variant"], run.axes["model.head.name"], run.axes["seed"])
        if key not in RESULTS:
            write_json(store.run_dir(run.id) / "status.json", {"state": "failed", "attempts": 1})
            continue
        epdms, collisions = RESULTS[key]
        params = 50.0 if key[0] == "flatten" else 40.0
        write_json(store.run_dir(run.id) / "metrics.json",
                   {"epdms": epdms, "collisions": collisions, "params_m": params,
                    "latency_ms": 10.0 + int(key[2])})
        write_atomic(store.run_dir(run.id) / "scenes.csv", "token,epdms,collisions\n" + "".join(
            f"t{i},{epdms},{collisions}\n" for i in range(3)))
        write_json(store.run_dir(run.id) / "status.json", {"state": "done", "attempts": 1})
    return path, sweep, store


def test_markdown_has_means_stds_n_bold_and_paper(filled):
    _, sweep, store = filled
    lines = render(build_table(sweep, store), "md").splitlines()
    assert lines[0] == ("| variant | mlp / EPDMS ↑ | mlp / collisions ↓ | mlp / Params (M) | "
                        "mlp / Latency (ms, CPU) ↓ | cascade / EPDMS ↑ | cascade / collisions ↓ | "
                        "cascade / Params (M) | cascade / Latency (ms, CPU) ↓ | EPDMS ↑ (paper) | "
                        "Params (M) (paper) | n |")
    # flatten mlp: epdms 81 ± 1.4 (std of 80, 82 = sqrt(2)); collisions 4 ± 1.4; latency 10, 11;
    # its paper EPDMS (99) is the column's largest number and stays plain
    assert lines[2] == ("| flatten | 81.0 ± 1.4 | 4.0 ± 1.4 | 50.0 | 10.5 | 83.5 ± 0.7 | **2.0 ± 0.0** | 50.0 "
                        "| 10.5 | 99.0 | – | 2 |")
    # gaussian wins epdms with mlp (85 > 81) and cascade (85.5 > 83.5, one seed: no ±), fewer
    # collisions with mlp; the paper's params sit beside ours
    assert lines[3] == ("| gaussian | **85.0 ± 1.4** | **1.0 ± 0.0** | 40.0 | 10.5 | **85.5** | 4.0 | 40.0 "
                        "| 10.0 | 85.0 | 51.6 | 1/2 |")


def test_latex_is_booktabs_with_grouped_columns(filled):
    _, sweep, store = filled
    tex = render(build_table(sweep, store), "latex")
    assert tex.startswith("\\begin{tabular}{lrrrrrrrrrrr}\n\\toprule\n")
    assert r"\multicolumn{4}{c}{mlp} & \multicolumn{4}{c}{cascade} \\" in tex
    assert r"\cmidrule(lr){2-5} \cmidrule(lr){6-9}" in tex
    assert (r"variant & EPDMS $\uparrow$ & collisions $\downarrow$ & Params (M) & "
            r"Latency (ms, CPU) $\downarrow$ & EPDMS $\uparrow$") in tex
    assert r"& EPDMS $\uparrow$ (paper) & Params (M) (paper) & $n$ \\" in tex
    assert (r"gaussian & \textbf{85.0 $\pm$ 1.4} & \textbf{1.0 $\pm$ 0.0} & 40.0 & 10.5 & \textbf{85.5} & "
            r"4.0 & 40.0 & 10.0 & 85.0 & 51.6 & 1/2 \\") in tex
    assert r"flatten & 81.0 $\pm$ 1.4 & 4.0 $\pm$ 1.4 & 50.0 & 10.5 & 83.5 $\pm$ 0.7 & \textbf{2.0 $\pm$ 0.0} & " \
           r"50.0 & 10.5 & 99.0 & -- & 2 \\" in tex
    assert tex.rstrip().endswith("\\bottomrule\n\\end{tabular}")


def test_csv_is_long_format_with_exact_numbers(filled, capsys):
    path, _, store = filled
    assert cli(["table", str(path), "--format", "csv", "--store", str(store.root)]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert rows[0] == "variant,model.head.name,metric,label,mean,std,n,paper,paper_label"
    assert "flatten,mlp,epdms,EPDMS ↑,81.0,1.4142135624,2,99.0,EPDMS ↑ (paper)" in rows
    assert "gaussian,mlp,epdms,EPDMS ↑,85.0,1.4142135624,2,85.0,EPDMS ↑ (paper)" in rows
    assert "gaussian,mlp,params_m,Params (M),40.0,0.0,2,51.6,Params (M) (paper)" in rows  # a real 0
    # one seed: the std is blank, for a metric and an extra alike
    assert "gaussian,cascade,collisions,collisions ↓,4.0,,1,," in rows
    assert "gaussian,cascade,latency_ms,\"Latency (ms, CPU) ↓\",10.0,,1,," in rows


def test_paper_file_gives_costs_and_where_it_timed_them(write_sweep, tmp_path):
    """The paper's params / MACs / latency from a paper file, beside ours, its latency marked with
    the paper's GPU (`measured_on`) and ours with the CPU, in every format."""
    (tmp_path / "paper.yaml").write_text(
        "measured_on: {latency_ms: RTX 3090}\n"
        "t6:\n  flatten: {epdms: 81.8, macs_g: 27.4, latency_ms: 18}\n"
        "  gaussian: {epdms: 84.5, macs_g: 35.7, latency_ms: 32}\n")
    spec = {**SPEC, "grid": {}, "table": {"rows": ["variant"], "metrics": ["epdms"],
                                          "extras": ["macs_g", "latency_ms"], "paper": "paper.yaml#t6"}}
    sweep, store = load_sweep(write_sweep(spec)), Store(tmp_path / "store")
    for run in sweep.runs:
        store.prepare(run.id, run.config)
        write_json(store.run_dir(run.id) / "metrics.json",
                   {"epdms": 80.0, "macs_g": 2.5, "latency_ms": 40.0 + int(run.axes["seed"])})
        write_json(store.run_dir(run.id) / "status.json", {"state": "done", "attempts": 1})
    table = build_table(sweep, store)
    md = render(table, "md").splitlines()
    assert md[0] == ("| variant | EPDMS ↑ | MACs (G) | Latency (ms, CPU) ↓ | EPDMS ↑ (paper) | MACs (G) (paper) "
                     "| Latency (ms, RTX 3090) ↓ (paper) | n |")
    assert md[3] == "| gaussian | 80.00 ± 0.00 | 2.50 | 40.50 | 84.50 | 35.70 | 32.00 | 2 |"
    assert (r"& MACs (G) (paper) & Latency (ms, RTX 3090) $\downarrow$ (paper) & $n$" in render(table, "latex"))
    assert ("flatten,latency_ms,\"Latency (ms, CPU) ↓\",40.5,0.7071067812,2,18,"
            "\"Latency (ms, RTX 3090) ↓ (paper)\"") in render(table, "csv").splitlines()


def test_swept_keys_get_readable_headers_and_sweeps_rename(write_sweep, tmp_path):
    spec = {**SPEC, "variants": {}, "grid": {"model.fusion.params.num_gaussians": [256, 512],
                                             "model.fusion.params.dropout": [0.0, 0.1]},
            "table": {"rows": ["model.fusion.params.num_gaussians", "model.fusion.params.dropout"],
                      "metrics": ["epdms"], "labels": {"epdms": "Extended PDMS"}}}
    table = build_table(load_sweep(write_sweep(spec)), Store(tmp_path / "store"))
    # a known key by its name, an unknown one by its last segment; the sweep's label keeps the arrow
    assert render(table, "md").splitlines()[0] == "| #Gaussians / dropout | Extended PDMS ↑ | n |"
    assert r"\#Gaussians / dropout & Extended PDMS $\uparrow$ & $n$" in render(table, "latex")


def test_without_per_scene_scores_nothing_is_bold(filled):
    _, sweep, store = filled
    for run in sweep.runs:
        (store.run_dir(run.id) / "scenes.csv").unlink(missing_ok=True)
    table = build_table(sweep, store)
    assert table.best == {} and "**" not in render(table, "md")


def test_an_axis_left_out_of_the_table_is_an_error(write_sweep, tmp_path):
    spec = {**SPEC, "table": {"rows": ["variant"], "metrics": ["epdms"]}}
    sweep = load_sweep(write_sweep(spec))
    with pytest.raises(UserError, match="axis 'model.head.name' has 2 levels"):
        build_table(sweep, Store(tmp_path / "store"))


def test_scale_shows_metrics_in_the_papers_units(filled):
    _, sweep, store = filled
    spec = sweep.spec.table.model_copy(update={"scale": {"epdms": 0.5}})
    sweep.spec = sweep.spec.model_copy(update={"table": spec})
    line = render(build_table(sweep, store), "md").splitlines()[2]
    assert line.startswith("| flatten | 40.5 ± 0.7 | 4.0 ± 1.4 |")  # epdms halved, collisions not


def test_compare_takes_one_column_group_or_each_in_turn(filled, capsys):
    path, sweep, store = filled
    args = ["compare", str(path), "gaussian", "flatten", "--store", str(store.root)]
    assert cli(args) == 0
    heads = [line for line in capsys.readouterr().out.splitlines() if " - " in line]
    assert heads == ["gaussian - flatten [mlp], epdms: +4.0000 [+2.0000, +6.0000], p = 0.000: significant",
                     "gaussian - flatten [cascade], epdms: +2.0000 [+1.5000, +2.5000], p = 0.000: significant"]
    assert cli(args + ["--group", "cascade", "--metric", "collisions"]) == 0
    assert capsys.readouterr().out.startswith("gaussian - flatten [cascade], collisions: +2.0000")
    assert cli(args + ["--group", "tiny"]) == 2
    assert "key '--group': not a column group" in capsys.readouterr().err


def test_label_table_builds_per_kind_and_failure_names():
    from gfexp.report.labels import metric_label

    assert (metric_label("epdms/merge").text, metric_label("epdms/merge").goal) == ("EPDMS (merge)", "max")
    assert (metric_label("fail/nc").text, metric_label("fail/nc").goal) == ("NC failures", "min")
    assert (metric_label("scenes/merge").text, metric_label("scenes/merge").goal) == ("scenes/merge", None)
    assert metric_label("params_m").goal is None and metric_label("flops_g").text == "FLOPs (G)"


def test_table_and_compare_read_the_runs_of_a_sweep_run_with_overrides(write_sweep, tmp_path, capsys):
    """`gfexp run SWEEP KEY=VALUE` gives its runs other ids: the table and compare find them only
    when given the same KEY=VALUE (e.g. a paper sweep run on NAVSIM data)."""
    path = write_sweep(SPEC)
    over = ["train.lr=0.002"]
    sweep, store = load_sweep(path, overrides=over), Store(tmp_path / "store")
    assert not {r.id for r in sweep.runs} & {r.id for r in load_sweep(path).runs}
    for run in sweep.runs:
        store.prepare(run.id, run.config)
        score = 80.0 if run.axes["variant"] == "flatten" else 85.0
        write_json(store.run_dir(run.id) / "metrics.json", {"epdms": score, "collisions": 1.0})
        write_atomic(store.run_dir(run.id) / "scenes.csv", "token,epdms,collisions\n" + "".join(
            f"t{i},{score + i},1.0\n" for i in range(3)))
        write_json(store.run_dir(run.id) / "status.json", {"state": "done", "attempts": 1})
    table = ["table", str(path), "--format", "csv", "--store", str(store.root)]
    assert cli(table + over) == 0
    assert "gaussian,mlp,epdms,EPDMS ↑,85.0,0.0,2,85.0,EPDMS ↑ (paper)" in capsys.readouterr().out.splitlines()
    assert cli(table) == 0  # without them: the sweep's own runs, none of which ran
    assert "gaussian,mlp,epdms,EPDMS ↑,,,0,85.0,EPDMS ↑ (paper)" in capsys.readouterr().out.splitlines()
    assert cli(["compare", str(path), "gaussian", "flatten", "--group", "mlp", "--store", str(store.root)]
               + over) == 0
    assert capsys.readouterr().out.startswith("gaussian - flatten [mlp], epdms: +5.0000")

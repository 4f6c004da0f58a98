"""results/collect_tables.py on a tiny real store: a sweep of toy runs (orch_jobs.scored, which
writes per-scene scores) launched by `gfexp run`, then rendered. It writes final tables only for
complete sweeps, regenerates the same bytes without touching a run, reports a widened sweep as
incomplete (and drops its stale final table), and fills the README's agreement section from the
bootstrap."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from gfexp.cli import main as cli
from gfexp.io import read_json
from gfexp.report.table import render_sweep
from gfexp.store import Store
from gfexp.sweep import load_sweep

SCRIPT = Path(__file__).parents[2] / "results" / "collect_tables.py"
SPEC = {
    "imports": ["orch_jobs"], "base": {"job": "scored", "train": {"epochs": 1}},
    # EPDMS 60 / 70 / 69.9 (+ 0.2 per seed); c scores other scenes high than b (epochs 2)
    "variants": {"a": {"train.lr": 0.001}, "b": {"train.lr": 0.002},
                 "c": {"train.lr": 0.00199, "train.epochs": 2}},
    "seeds": [0, 1], "metrics": [{"name": "epdms"}, {"name": "pdms"}],
    "table": {"rows": ["variant"], "metrics": ["epdms", "pdms"], "reference": "a", "digits": 1,
              "scale": {"epdms": 100, "pdms": 100},
              "paper": {"a": {"epdms": 80.0}, "b": {"epdms": 85.0}, "c": {"epdms": 84.0}}},
    "engine": {"jobs": 2},
}


@pytest.fixture(scope="module")
def collect():
    spec = importlib.util.spec_from_file_location("collect_tables", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["collect_tables"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    yield module
    del sys.modules["collect_tables"]


@pytest.fixture
def ran(write_sweep, tmp_path, ledger):
    path = write_sweep(SPEC, name="tiny.yaml")
    assert cli(["run", str(path), "--no-table"]) == 0
    assert len(ledger()) == 6
    readme = tmp_path / "README.md"
    readme.write_text("# Measured figures\n\nkept above\n")
    return path, tmp_path, readme


def render(collect, path, tmp_path, readme):
    args = [str(path), "--store", str(tmp_path / "store"), "--out", str(tmp_path / "small"), "--readme", str(readme)]
    assert collect.main(args) == 0
    return {p.name: p.read_bytes() for p in sorted((tmp_path / "small").iterdir())}


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p): (p.stat().st_mtime_ns, p.stat().st_size) for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_complete_sweep_renders_md_and_tex_with_its_provenance(collect, ran):
    path, tmp_path, readme = ran
    files = render(collect, path, tmp_path, readme)
    assert sorted(files) == ["README.md", "tiny.md", "tiny.tex"]
    md, tex = files["tiny.md"].decode(), files["tiny.tex"].decode()
    store = Store(tmp_path / "store")
    sweep = load_sweep(path)
    assert render_sweep(sweep, store, "md").rstrip() in md and render_sweep(sweep, store, "latex").rstrip() in tex
    # 60.0 and 60.2 over the seeds; b and c 10 and 9.9 points above a (c on reordered scenes)
    assert "| a | 60.1 ± 0.1 | ref | 50.1 ± 0.1 | ref | 80.0 | 2 |" in md
    assert "| c | 70.0 ± 0.1 | +9.9 [+8.3, +11.5] | 60.0 ± 0.1 | +9.9 [+8.3, +11.5] | 84.0 | 2 |" in md
    assert f"Runs: `gfexp run {path.resolve()}` (store `{store.root.resolve()}`)" in md
    walls = [read_json(store.run_dir(r.id) / "status.json")["duration_s"] for r in sweep.runs]
    assert f"Wall time: {sum(walls) / 3600:.2f} h in all over 6 runs" in md
    commit = read_json(store.run_dir(sweep.runs[0].id) / "env.json")["git_commit"][:7]
    assert f"Commit(s) of the runs: {commit} (6 runs)." in md
    for run, wall in zip(sweep.runs, walls):
        line = f"| `{run.id}` | {run.axes['variant']} | {run.axes['seed']} | done | {wall / 60:.1f} min | {commit} |"
        assert line in md
    assert tex.startswith("% tiny (small scale)") and "\\begin{tabular}" in tex
    assert "| tiny | `" in files["README.md"].decode() and "| complete | 6/6 |" in files["README.md"].decode()


def test_regenerating_touches_no_run_and_writes_the_same_bytes(collect, ran, ledger):
    path, tmp_path, readme = ran
    before = snapshot(tmp_path / "store")
    first, first_readme = render(collect, path, tmp_path, readme), readme.read_text()
    second = render(collect, path, tmp_path, readme)
    assert first == second and readme.read_text() == first_readme
    assert snapshot(tmp_path / "store") == before and len(ledger()) == 6  # nothing ran, nothing written


def test_the_agreement_section_says_which_orderings_hold(collect, ran):
    path, tmp_path, readme = ran
    render(collect, path, tmp_path, readme)
    text = readme.read_text()
    assert text.startswith("# Measured figures\n\nkept above\n\n" + collect.AGREEMENT_BEGIN)
    assert text.count("## Agreement with the paper") == 1
    # b and c beat a by 10 and 9.9 points (the paper: +5, +4): both hold, by the table's own Δ
    assert "| b > a | +5.0 | +10.0 [+9.8, +10.2] | holds |" in text
    assert "| c > a | +4.0 | +9.9 [+8.3, +11.5] | holds |" in text
    # b - c is +0.1 on the mean, but c's scenes are reordered (+-5 per scene): inside the noise
    line = next(x for x in text.splitlines() if x.startswith("| b > c |"))
    assert line.startswith("| b > c | +1.0 | +0.1 [-") and line.endswith("| holds on the mean, inside the noise |")
    assert ("EPDMS, 3 pairs of rows with the paper's numbers. The paper's ordering holds: 2; reversed: 0; "
            "inside the noise (95 % interval holds 0): 1.") in text
    render(collect, path, tmp_path, readme)
    assert readme.read_text() == text  # rewritten in place between the markers, not appended


def test_a_widened_sweep_is_incomplete_until_its_runs_are_done(collect, ran, write_sweep, ledger):
    path, tmp_path, readme = ran
    render(collect, path, tmp_path, readme)
    wider = write_sweep({**SPEC, "seeds": [0, 1, 2]}, name="tiny.yaml")
    files = render(collect, wider, tmp_path, readme)
    assert sorted(files) == ["README.md", "tiny.partial.md"]  # the old final table is gone
    partial = files["tiny.partial.md"].decode()
    assert partial.startswith("# tiny (small scale): INCOMPLETE, 6/9 runs done")
    assert "## Runs not done (3)" in partial and partial.count("| not started |") == 3
    assert "| incomplete | 6/9 |" in files["README.md"].decode()
    assert "### tiny\n\nPending: 6/9 runs done" in readme.read_text() and "| b > a |" not in readme.read_text()
    assert len(ledger()) == 6
    assert cli(["run", str(wider), "--no-table"]) == 0  # resumes: only the three new runs train
    assert len(ledger()) == 9
    assert sorted(render(collect, wider, tmp_path, readme)) == ["README.md", "tiny.md", "tiny.tex"]


def test_a_bad_sweep_exits_2_naming_it(collect, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seeeds: [0]\n")
    assert collect.main([str(bad), "--out", str(tmp_path / "o"), "--readme", str(tmp_path / "R.md")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "seeeds" in err and not (tmp_path / "o").exists()


def test_results_collect_keeps_the_agreement_section_when_it_rewrites_the_readme(collect, ran):
    path, tmp_path, readme = ran
    render(collect, path, tmp_path, readme)
    spec = importlib.util.spec_from_file_location("results_collect", SCRIPT.parent / "collect.py")
    figures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(figures)
    kept = figures.kept_agreement(readme)
    section = readme.read_text().split("kept above\n\n", 1)[1]
    assert kept == "\n" + section and "| b > a | +5.0 |" in kept
    assert figures.kept_agreement(tmp_path / "nothing.md") == ""


def test_the_agreement_is_judged_on_the_first_headline_the_paper_gives(write_sweep):
    """Table 3 shows EPDMS beside DS but the paper's Table 3 has only DS: its orderings are DS's."""
    from gfexp.report.agreement import headline

    spec = {"imports": ["orch_jobs"], "base": {"job": "echo"},
            "variants": {"a": {"model.fusion.name": "flatten"}, "b": {"model.fusion.name": "gaussian"}},
            "metrics": [{"name": "epdms", "goal": "max"}, {"name": "ds", "goal": "max"}],
            "table": {"metrics": ["epdms", "ds"], "paper": {"a": {"ds": 70.0}, "b": {"ds": 80.0}}}}
    assert headline(load_sweep(write_sweep(spec))) == "ds"
    spec["table"]["paper"] = {"a": {"ds": 70.0, "epdms": 80.0}, "b": {"epdms": 81.0}}
    assert headline(load_sweep(write_sweep(spec))) == "epdms"
    del spec["table"]["paper"]
    assert headline(load_sweep(write_sweep(spec))) == "epdms"  # no paper: the first headline shown

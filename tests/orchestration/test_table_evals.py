"""Tables choose the evaluation they show: an `evals:` axis over a hand-made store whose runs are
laid out as an older store holds them (metrics.json at the root, no eval.json), and the run's own
evaluation shown only while its recorded definition is today's (scorer version included)."""

from __future__ import annotations

import pytest

from gfexp.errors import UserError
from gfexp.eval import records
from gfexp.io import write_atomic, write_json
from gfexp.report.table import build_table, render
from gfexp.store import Store
from gfexp.sweep import load_sweep

SWEEP = {
    "imports": ["orch_jobs"],
    "base": {"job": "echo"},
    "variants": {"flatten": {"model.fusion.name": "flatten"}, "gaussian": {"model.fusion.name": "gaussian"}},
    "evals": {"postproc": {"eval.postproc": [None, "smooth"]}},
    "metrics": [{"name": "epdms", "goal": "max"}],
    "table": {"metrics": ["epdms"], "extras": ["params_m"], "digits": 1},
}


@pytest.fixture
def legacy_store(write_sweep, tmp_path):
    """Two done runs with a checkpoint file, and a smoothed record of flatten only."""
    path = write_sweep(SWEEP)
    sweep, store = load_sweep(path), Store(tmp_path / "store")
    for run, epdms in zip(sweep.runs, (80.0, 70.0)):
        d = store.prepare(run.id, run.config)
        write_json(d / "metrics.json", {"epdms": epdms, "params_m": 50.0})
        write_atomic(d / "checkpoint.pt", f"weights of {run.id}")
        write_json(d / "status.json", {"state": "done", "attempts": 1})
    flatten = next(r for r in sweep.evaluated if r.evaluation is not None and r.axes["variant"] == "flatten")
    key = records.evaluation_key(store.run_dir(flatten.id), {**flatten.config, "eval": flatten.evaluation})
    (store.run_dir(flatten.id) / "eval" / key).mkdir(parents=True)
    write_json(store.run_dir(flatten.id) / "eval" / key / "metrics.json", {"epdms": 90.0})
    return path, sweep, store


def _record_as_trained(store, run, **changes):
    """The root eval.json the runner writes at training (its definition), with `changes` to it."""
    d = store.run_dir(run.id)
    defn = records.definition({**run.config}, checkpoint=records.checkpoint_digest(d))
    records.write_definition(d, {**defn, **changes})


def test_an_evals_axis_gives_one_row_per_evaluation_saying_what_was_applied(legacy_store):
    _, sweep, store = legacy_store
    assert len(sweep.runs) == 2 and len(sweep.evaluated) == 4  # trained twice, shown four times
    for run in sweep.runs:
        _record_as_trained(store, run)
    lines = render(build_table(sweep, store), "md").splitlines()
    assert lines[0] == "| variant / postproc | EPDMS ↑ | Params (M) | n |"
    assert lines[2:6] == ["| flatten / none | 80.0 | 50.0 | 1 |",   # the root record, as trained
                          "| flatten / smooth | 90.0 | 50.0 | 1 |",  # eval/<key>, the run's params
                          "| gaussian / none | 70.0 | 50.0 | 1 |",
                          "| gaussian / smooth | – | – | 0/1 |"]     # not evaluated yet
    assert [(r.axes["variant"], r.axes["postproc"]) for r in records.stale_evaluations(sweep, store)] == [
        ("gaussian", "smooth")]


def test_without_an_evals_axis_a_table_shows_the_evaluation_as_trained(legacy_store, write_sweep):
    _, sweep, store = legacy_store
    plain = load_sweep(write_sweep({k: v for k, v in SWEEP.items() if k != "evals"}, name="plain.yaml"))
    assert [r.id for r in plain.runs] == [r.id for r in sweep.runs]  # the axis trains nothing new
    for run in plain.runs:
        _record_as_trained(store, run)
    lines = render(build_table(plain, store), "md").splitlines()
    assert lines[2:4] == ["| flatten | 80.0 | 50.0 | 1 |", "| gaussian | 70.0 | 50.0 | 1 |"]


def test_an_evaluation_by_another_scorer_or_of_unknown_definition_is_not_shown(legacy_store, write_sweep):
    """One table never mixes two scorers: a run's own evaluation made by an older scorer version, or
    by a store from before definitions were recorded, waits for `gfexp run` to evaluate it again."""
    _, _, store = legacy_store
    plain = load_sweep(write_sweep({k: v for k, v in SWEEP.items() if k != "evals"}, name="plain.yaml"))
    flatten, gaussian = plain.runs
    _record_as_trained(store, flatten, scorer_version="gfexp-pdm-1")  # gaussian: no eval.json at all
    lines = render(build_table(plain, store), "md").splitlines()
    assert lines[2:4] == ["| flatten | – | – | 0/1 |", "| gaussian | – | – | 0/1 |"]
    assert [r.id for r in records.stale_evaluations(plain, store)] == [flatten.id, gaussian.id]
    key = records.evaluation_key(store.run_dir(flatten.id), flatten.config)  # `gfexp run` records it here
    (store.run_dir(flatten.id) / "eval" / key).mkdir(parents=True)
    write_json(store.run_dir(flatten.id) / "eval" / key / "metrics.json", {"epdms": 81.0})
    assert render(build_table(plain, store), "md").splitlines()[2] == "| flatten | 81.0 | 50.0 | 1 |"
    assert [r.id for r in records.stale_evaluations(plain, store)] == [gaussian.id]


def test_a_bad_evals_axis_names_its_key():
    spec = {**SWEEP, "imports": [], "base": {}}
    with pytest.raises(UserError, match=r"key 'evals.postproc.eval.postproc': unknown postproc.*smooth"):
        load_sweep({**spec, "evals": {"postproc": {"eval.postproc": ["smoth"]}}}, file="s.yaml")
    with pytest.raises(UserError, match=r"key 'evals.p.train.lr': an evals axis sets evaluation keys only"):
        load_sweep({**spec, "evals": {"p": {"train.lr": [0.1]}}}, file="s.yaml")
    with pytest.raises(UserError, match=r"key 'evals.variant'.*already an axis"):
        load_sweep({**spec, "evals": {"variant": {"eval.postproc": [None]}}}, file="s.yaml")


def test_agreement_leaves_out_a_column_group_without_per_scene_scores(legacy_store, write_sweep, tmp_path):
    """Only the smoothed evaluations have scenes.csv (as only Table 3's closed loop has DS): the
    orderings are those of that group, not a list of 'not tested' for the other."""
    from gfexp.report.agreement import orderings

    path = write_sweep({**SWEEP, "table": {**SWEEP["table"], "columns": ["postproc"], "paper": {
        "flatten": {"epdms": 80.0}, "gaussian": {"epdms": 70.0}}}}, name="paper.yaml")
    sweep, store = load_sweep(path), legacy_store[2]
    for run, score in zip(sweep.runs, (90.0, 60.0)):
        _record_as_trained(store, run)
        smooth = next(r for r in sweep.evaluated if r.id == run.id and r.evaluation is not None)
        key = records.evaluation_key(store.run_dir(run.id), {**run.config, "eval": smooth.evaluation})
        folder = store.run_dir(run.id) / "eval" / key
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / "metrics.json", {"epdms": score})
        write_atomic(folder / "scenes.csv", "token,epdms\n" + "".join(f"t{i},{score + i}\n" for i in range(3)))
    found = orderings(sweep, store)
    assert [(o.group, o.a, o.b, o.verdict) for o in found] == [("smooth", "flatten", "gaussian", "holds")]

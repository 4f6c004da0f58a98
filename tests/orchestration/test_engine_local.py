"""The local engine: failures are recorded and do not stop the sweep; reruns skip done runs, retry
failed ones and run only what a widened grid added; kill -9 and two concurrent sweeps never make a
run happen twice."""

from __future__ import annotations

import collections
import contextlib
import json
import os
import signal
import subprocess
import sys
import time

from gfexp.cli import main as cli
from gfexp.engine.base import bound_to
from gfexp.engine.local import LocalEngine
from gfexp.store import Store
from gfexp.sweep import load_sweep

TOY = {"imports": ["orch_jobs"], "base": {"job": "echo", "train": {"epochs": 1}}}


def _states(store: Store, sweep) -> dict[str, str]:
    return {r.axes.get("variant", r.id): store.state(r.id) for r in sweep.runs}


def test_failures_are_recorded_and_the_sweep_goes_on(write_sweep, tmp_path):
    path = write_sweep({**TOY, "variants": {
        "ok": {"train.lr": 0.002}, "raises": {"job": "raise"}, "nan": {"job": "nan"},
        "killed": {"job": "suicide"}, "ok2": {"train.lr": 0.003}}, "engine": {"jobs": 2}})
    assert cli(["run", str(path), "--no-table"]) == 1
    sweep, store = load_sweep(path), Store(tmp_path / "store")
    assert _states(store, sweep) == {"ok": "done", "raises": "failed", "nan": "failed",
                                     "killed": "failed", "ok2": "done"}
    by_variant = {r.axes["variant"]: r.id for r in sweep.runs}
    raised = store.status(by_variant["raises"])
    assert raised["error"] == "RuntimeError: planned failure of seed 0"
    assert "Traceback" in raised["traceback"] and "raise RuntimeError" in raised["traceback"]
    assert store.status(by_variant["nan"])["error"] == "FloatingPointError: metric 'score' is nan"
    assert store.metrics(by_variant["nan"]) is None  # a NaN run leaves no metrics behind
    killed = store.status(by_variant["killed"])
    assert killed["error"] == "killed by signal SIGKILL" and "gfexp.runner" in killed["traceback"]
    ok = store.metrics(by_variant["ok"])
    assert ok["score"] == 0.002 * 1000 + 0 + 1  # echo: lr * 1000 + seed / 10 + epochs
    run_dir = store.run_dir(by_variant["ok"])
    for name in ("config.yaml", "status.json", "metrics.json", "env.json", "log.txt"):
        assert (run_dir / name).is_file(), name
    env = json.loads((run_dir / "env.json").read_text())
    assert env["versions"]["gfexp"] and env["device"] == "cpu" and "python" in env
    assert env["allocator"].startswith("glibc") or "default" in env["allocator"]  # what gfexp/allocator.py did
    assert store.query("SELECT count(*) FROM runs WHERE state = 'done'") == [(2,)]


def test_a_run_past_its_timeout_is_killed_and_recorded(write_sweep, tmp_path, monkeypatch):
    monkeypatch.setenv("GFEXP_TEST_SLEEP_S", "120")
    path = write_sweep({**TOY, "base": {"job": "sleep"}})
    start = time.monotonic()
    assert cli(["run", str(path), "--timeout-s", "2"]) == 1
    assert time.monotonic() - start < 60  # it did not wait for the 120 s sleep
    status = Store(tmp_path / "store").status(load_sweep(path).runs[0].id)
    assert (status["state"], status["error"]) == ("failed", "timed out after 2 s")


def test_rerun_skips_done_retries_failed_and_runs_only_what_a_wider_grid_adds(
        write_sweep, tmp_path, ledger):
    spec = {**TOY, "grid": {"train.lr": [0.001]}, "variants": {"ok": {}, "bad": {"job": "raise"}}}
    path = write_sweep(spec)
    assert cli(["run", str(path)]) == 1
    assert len(ledger()) == 1  # the echo run; the raising one writes nothing
    assert cli(["run", str(path)]) == 1
    assert len(ledger()) == 1  # done run skipped
    store = Store(tmp_path / "store")
    bad = next(r for r in load_sweep(path).runs if r.axes["variant"] == "bad")
    assert store.status(bad.id)["attempts"] == 2  # failed run retried
    path = write_sweep({**spec, "grid": {"train.lr": [0.001, 0.002]}, "variants": {"ok": {}}})
    assert cli(["run", str(path)]) == 0
    lines = ledger()
    assert len(lines) == 2 and lines[0][0] != lines[1][0]  # only the new run ran
    frozen = json.loads((tmp_path / "store" / "sweeps" / "sweep.json").read_text())
    assert [r["axes"]["train.lr"] for r in frozen["runs"]] == ["0.001", "0.002"]


def _sweep_process(path, env=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gfexp.cli", "run", str(path), "--no-table"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)


def _done_count(store: Store) -> int:
    return sum(e.state == "done" for e in store.scan())


@contextlib.contextmanager
def cpu_hog(processes: int | None = None):
    """Busy loops on every core for the block: a slow, loaded machine (issue 11: the kill -9 test
    once failed under load)."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(processes or os.cpu_count() or 2)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def _wait_for(condition, what: str, timeout_s: float = 120.0) -> None:
    """Poll `condition` until it holds; the bound is for a hung test only, never a timing."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.02)


def test_kill_9_mid_sweep_then_rerun_does_every_run_exactly_once(write_sweep, tmp_path, ledger,
                                                                 monkeypatch):
    """Under a CPU hog. The kill lands at a known point, not a moment: the lr 0.001 runs are done
    and both lr 0.002 runs are inside their job, held at a gate the test opens after the kill."""
    gate = tmp_path / "gate"
    monkeypatch.setenv("GFEXP_TEST_GATE", str(gate))
    monkeypatch.setenv("GFEXP_TEST_FREE_LR", "0.001")
    path = write_sweep({**TOY, "base": {"job": "gate"}, "grid": {"train.lr": [0.001, 0.002]},
                        "seeds": [0, 1], "engine": {"jobs": 2}})
    store = Store(tmp_path / "store")
    held = {r.id for r in load_sweep(path).runs if r.axes["train.lr"] == "0.002"}
    with cpu_hog():
        proc = _sweep_process(path)
        _wait_for(lambda: _done_count(store) == 2 and held <= {run for run, e in ledger() if e == "start"},
                  "two runs done and the other two held at the gate")
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert _done_count(store) == 2
        gate.touch()  # a run that outlived the sweep would finish now: the rerun must not redo it
        assert cli(["run", str(path), "--no-table"]) == 0
    assert _done_count(store) == 4
    done = collections.Counter(run for run, event in ledger() if event == "done")
    assert sorted(done.values()) == [1] * 4  # every run finished exactly once


def test_a_run_keeps_its_claim_while_it_runs_even_when_its_sweep_is_gone(write_sweep, tmp_path, ledger,
                                                                          monkeypatch):
    """The race behind the flaky kill -9 test: the lock was the sweep's alone, so a run that outlived
    its sweep (killed between fork and PR_SET_PDEATHSIG) was claimed and run again by the rerun."""
    gate = tmp_path / "gate"
    monkeypatch.setenv("GFEXP_TEST_GATE", str(gate))
    path = write_sweep({**TOY, "base": {"job": "gate"}})
    run, store = load_sweep(path).runs[0], Store(tmp_path / "store")
    store.prepare(run.id, run.config)
    engine = LocalEngine(jobs=1)
    engine.setup()
    lock = store.try_lock(run.id)
    store.mark_running(run.id, engine="local")
    handle = engine.start(store.run_dir(run.id), [], lock=lock)
    _wait_for(lambda: ledger(), "the run to start")
    lock.release()  # what the sweep's death does to its own descriptor
    assert store.try_lock(run.id) is None  # still claimed: the runner holds the lock too
    gate.touch()
    handle.wait(timeout=120)
    again = store.try_lock(run.id)
    assert again is not None and store.state(run.id) == "done"
    again.release()


def test_a_run_whose_sweep_died_before_it_was_bound_exits_at_once():
    """The other half: a child forked by a sweep that died before PR_SET_PDEATHSIG was set would
    never be killed; it sees it has another parent and exits before running anything."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                             preexec_fn=bound_to(os.getpid() + 10_000_000))
    assert child.wait(timeout=30) == 75


def test_two_concurrent_sweeps_on_one_store_never_run_a_run_twice(write_sweep, tmp_path, ledger,
                                                                  monkeypatch):
    monkeypatch.setenv("GFEXP_TEST_SLEEP_S", "0.3")
    path = write_sweep({**TOY, "base": {"job": "sleep"}, "grid": {"train.lr": [0.001, 0.002]},
                        "seeds": [0, 1], "engine": {"jobs": 2}})
    procs = [_sweep_process(path, env=dict(os.environ)) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert _done_count(Store(tmp_path / "store")) == 4
    starts = collections.Counter(run for run, event in ledger() if event == "start")
    assert sorted(starts.values()) == [1] * 4  # no run started twice, by either process


def test_gpu_slots_are_handed_out_one_per_run(write_sweep, tmp_path, monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "3,5")  # the GPUs this sweep may use
    path = write_sweep({**TOY, "base": {"job": "gpu_slot"}, "seeds": [0, 1, 2, 3],
                        "engine": {"jobs": 4}, "resources": {"gpus": 1}})
    assert cli(["run", str(path)]) == 0
    store = Store(tmp_path / "store")
    gpus = sorted(store.metrics(e.id)["gpu"] for e in store.scan())
    assert set(gpus) <= {3.0, 5.0} and len(set(gpus)) == 2
    path = write_sweep({**TOY, "base": {"job": "gpu_slot", "seed": 9}, "resources": {"gpus": 0}},
                       name="cpu.yaml")
    assert cli(["run", str(path)]) == 0
    cpu_run = load_sweep(path).runs[0]
    assert store.metrics(cpu_run.id)["gpu"] == -1.0  # a run without GPUs sees none


def test_ctrl_c_stops_cleanly_and_keeps_finished_runs(write_sweep, tmp_path, monkeypatch):
    monkeypatch.setenv("GFEXP_TEST_SLEEP_S", "0.5")
    path = write_sweep({**TOY, "base": {"job": "sleep"}, "variants": {"fast": {"job": "echo"},
                                                                      "slow": {"train.lr": 0.002}},
                        "seeds": [0, 1]})
    store = Store(tmp_path / "store")
    proc = _sweep_process(path)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        states = [e.state for e in store.scan()]
        if "done" in states and "running" in states:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    entries = list(store.scan())
    assert {e.state for e in entries} <= {"done", "failed", "pending"}  # nothing left 'running'
    interrupted = [e for e in entries if e.state == "failed"]
    assert interrupted and all(e.error == "interrupted" for e in interrupted)
    done_before = {e.id for e in entries if e.state == "done"}
    assert done_before and all(store.metrics(i) is not None for i in done_before)


def test_runs_get_the_cores_shared_out_unless_the_user_set_threads(monkeypatch):
    from gfexp.engine.local import thread_env

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr("os.cpu_count", lambda: 8)
    assert thread_env(2, None) == {"OMP_NUM_THREADS": "4", "MKL_NUM_THREADS": "4"}
    assert thread_env(16, None)["OMP_NUM_THREADS"] == "1"
    assert thread_env(1, 3.0)["OMP_NUM_THREADS"] == "3"  # resources.cpus wins
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    assert thread_env(2, None) == {}

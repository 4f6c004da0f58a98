"""The store: atomic files, exclusive run locks, and an index rebuilt from the directories."""

from __future__ import annotations

import json

from gfexp.io import write_json
from gfexp.store import RunLock, Store


def test_lock_is_exclusive_until_released(tmp_path):
    store = Store(tmp_path)
    store.prepare("0123456789abcdef", {"seed": 0})
    first = store.try_lock("0123456789abcdef")
    assert first is not None
    assert store.try_lock("0123456789abcdef") is None  # a second holder (fresh descriptor) is refused
    first.release()
    again = RunLock.try_acquire(store.run_dir("0123456789abcdef"))
    assert again is not None
    again.release()


def test_index_is_rebuilt_from_directories_only(tmp_path):
    store = Store(tmp_path)
    states = {"aaaaaaaaaaaaaaaa": "done", "bbbbbbbbbbbbbbbb": "failed", "cccccccccccccccc": "pending"}
    for run_id, state in states.items():
        store.prepare(run_id, {"seed": 0})
        write_json(store.run_dir(run_id) / "status.json", {"state": state, "attempts": 1})
    write_json(store.run_dir("aaaaaaaaaaaaaaaa") / "metrics.json", {"epdms": 0.5})
    (tmp_path / "not-a-run").mkdir()  # other folders are ignored
    store.rebuild_index()
    rows = store.query("SELECT id, state, metrics FROM runs ORDER BY id")
    assert [(r[0], r[1]) for r in rows] == sorted(states.items())
    assert json.loads(rows[0][2]) == {"epdms": 0.5} and rows[1][2] is None
    write_json(store.run_dir("cccccccccccccccc") / "status.json", {"state": "done", "attempts": 2})
    write_json(store.run_dir("cccccccccccccccc") / "metrics.json", {"epdms": 0.7})
    store.rebuild_index()  # the directories are the truth: the index follows them
    assert store.query("SELECT count(*) FROM runs WHERE state = 'done'") == [(2,)]


def test_atomic_writes_leave_no_temporary_files(tmp_path):
    store = Store(tmp_path)
    path = store.prepare("dddddddddddddddd", {"train": {"lr": 0.001}})
    for attempt in range(3):
        write_json(path / "status.json", {"state": "running", "attempts": attempt})
    assert sorted(p.name for p in path.iterdir()) == ["config.yaml", "status.json"]
    assert store.status("dddddddddddddddd")["attempts"] == 2

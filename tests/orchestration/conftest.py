"""Shared helpers: the tiny test jobs (orch_jobs.py, a plugin module named in sweeps' `imports:`)
are made importable here and in every process the engines start; one Ray instance per session."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
import yaml

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
# Subprocesses (runners, Ray workers) find `orch_jobs` through PYTHONPATH, set before any start.
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")]))


@pytest.fixture
def write_sweep(tmp_path):
    """write_sweep(spec: dict, name='sweep.yaml') -> Path; the store defaults to tmp_path/store."""

    def write(spec: dict, name: str = "sweep.yaml") -> Path:
        spec = {"store": str(tmp_path / "store"), **spec}
        path = tmp_path / name
        path.write_text(yaml.safe_dump(spec, sort_keys=False))
        return path

    return write


@pytest.fixture
def ledger(tmp_path, monkeypatch):
    """A file every toy job appends `<run id> <event>` to; returns a reader of its lines."""
    path = tmp_path / "ledger.txt"
    monkeypatch.setenv("GFEXP_TEST_LEDGER", str(path))

    def read() -> list[tuple[str, str]]:
        if not path.exists():
            return []
        return [tuple(line.split()) for line in path.read_text().splitlines() if line.strip()]

    return read


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray instance for the whole test session."""
    try:
        import ray
    except ImportError:
        pytest.skip("ray is not installed (it is the optional `ray` extra: pip install 'gfexp[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.environ["PYTHONPATH"]}})
    yield ray
    ray.shutdown()

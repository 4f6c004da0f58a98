"""gfexp/allocator.py: glibc's thresholds raised once per process, or left alone when asked."""

import ctypes
import subprocess
import sys

import pytest

from gfexp.allocator import MMAP_THRESHOLD, keep_freed_memory

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")


def _in_fresh_process(env_value: str | None) -> str:
    code = "from gfexp.allocator import keep_freed_memory as k; print(k()); print(k())"
    env = None if env_value is None else {**__import__("os").environ, "GFEXP_KEEP_FREED_MEMORY": env_value}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    first, second = out.stdout.splitlines()
    assert first == second  # applied once, the same answer after
    return first


def test_glibc_keeps_freed_blocks_below_32_mb():
    state = keep_freed_memory()
    try:
        ctypes.CDLL(None).gnu_get_libc_version
    except AttributeError:
        pytest.skip("not glibc")
    assert state.startswith("glibc ") and "mmap threshold 32 MB" in state and "trim threshold 2047 MB" in state
    assert MMAP_THRESHOLD == 32 * 2**20  # glibc refuses a larger M_MMAP_THRESHOLD on 64-bit


def test_switched_off_by_the_environment():
    assert _in_fresh_process("0") == "glibc defaults (GFEXP_KEEP_FREED_MEMORY=0)"
    assert _in_fresh_process(None) == keep_freed_memory()

"""Keep glibc's allocator from handing freed memory back to the kernel between steps (Linux only).

A training step or a paper-preset forward allocates and frees tensors of 4-30 MB by the dozen
(a bev layer's 6400 x 512 FFN activations, deformable-attention sample blocks). By default glibc
serves such blocks with a fresh mmap, or trims the heap's top once enough of it is free, so the
next block of the same size faults every page in again and the kernel zeroes it: copies of 26 MB
ran at 1-2 GB/s in the bev backend's profile. `keep_freed_memory` raises glibc's mmap threshold to
its largest value (32 MB) and its trim threshold to 2 GB, so freed blocks are reused as they are.
It changes no result, only speed and the process's resident memory, which stays near its peak
(jemalloc and tcmalloc, the allocators PyTorch's CPU tuning guides preload, cache freed blocks
likewise). Set
GFEXP_KEEP_FREED_MEMORY=0 to leave glibc's defaults (to measure the difference).

Called once at the start of `gfexp` commands and of each run's process; runs and benches record
what it did (`allocator` in env.json and in the bench's machine block).
"""

from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
MMAP_THRESHOLD = 32 << 20  # glibc's ceiling for M_MMAP_THRESHOLD on 64-bit (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 2**31 - 1  # mallopt takes an int
DEFAULT = "glibc defaults"

_state: str | None = None


def keep_freed_memory() -> str:
    """Apply the settings once per process; returns what is in force, for the environment records."""
    global _state
    if _state is None:
        _state = _apply()
    return _state


def _apply() -> str:
    if os.environ.get("GFEXP_KEEP_FREED_MEMORY", "1") == "0":
        return f"{DEFAULT} (GFEXP_KEEP_FREED_MEMORY=0)"
    if not sys.platform.startswith("linux"):
        return "the platform's default"
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version.restype = ctypes.c_char_p
        version = libc.gnu_get_libc_version().decode()
    except (OSError, AttributeError):
        return "the platform's default (not glibc)"
    if libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) != 1 or libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) != 1:
        return f"{DEFAULT} (glibc {version} refused mallopt)"
    return f"glibc {version}: mmap threshold {MMAP_THRESHOLD >> 20} MB, trim threshold {TRIM_THRESHOLD >> 20} MB"

"""Process-level tuning for the batched core's hot loop.

The core allocates a few MB of temporaries per step at B=1024.  glibc hands blocks above its
mmap threshold straight back to the kernel on free, so every step would pay the page faults
of mapping them again (about a quarter of the step time, measured in benchmarks/).  Raising
the mmap and trim thresholds keeps those blocks in the heap for reuse.  Rollout workers and
benchmarks call this once at start-up; it changes nothing but memory reuse.
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's ceiling on 64-bit
_TRIM_THRESHOLD = 512 * 1024 * 1024


def tune_allocator() -> bool:
    """Raise glibc's mmap/trim thresholds; False where the C library is not glibc."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) == 1
    ok &= mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1
    return bool(ok)

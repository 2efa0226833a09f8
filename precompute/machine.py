"""What this machine offers the precompute and the kernel (no third-party imports: pe_jax's package
import reads it before JAX starts)."""

from __future__ import annotations

import ctypes
import os
import sys


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the platform has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


#: glibc's mallopt parameters (malloc.h) and the values :func:`keep_freed_memory` sets.
#: M_TRIM_THRESHOLD takes an int, so 2 GiB is its most.
MALLOC_OPTIONS = {"M_ARENA_MAX": (-8, 1), "M_MMAP_MAX": (-4, 0), "M_TRIM_THRESHOLD": (-1, 2**31 - 1)}


def keep_freed_memory() -> bool:
    """Make glibc's malloc keep what a process frees for its next allocations, instead of handing it
    back to the kernel and page-faulting it in again.

    XLA's CPU runtime allocates a program's buffers afresh on every call. glibc serves blocks from
    32 MB up with their own mmap and unmaps them when freed, and it unmaps a thread's whole heap
    when that empties; every call of a field chunk then faulted its temporaries in again, 4 kB at a
    time. office256's guard field took 10.7 million minor faults and 30 s of system time of its 64 s
    (README, "Scale"). Here one arena serves every thread (XLA's allocate from its pool threads),
    large blocks come from that heap, and up to 2 GiB of its free top is kept. The cost is a higher
    peak RSS, since that heap fragments: office256 as a user runs it 2.99 → 3.13 GiB, and 5.1 →
    6.1 GB in benchmarks/scaling.py, whose four kernel runs follow the fields. No-op where the C library has no mallopt (not glibc
    on Linux); ``PE_JAX_NO_MALLOC_DEFAULTS=1`` keeps glibc's defaults. Call it before the process
    starts threads (pe_jax's import does): an arena limit set later binds only new threads.
    → whether every option was set."""
    if os.environ.get("PE_JAX_NO_MALLOC_DEFAULTS") or not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all([mallopt(param, value) == 1 for param, value in MALLOC_OPTIONS.values()])  # a list: tries each

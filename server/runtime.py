"""Process-wide tuning for the engine's hot path (called by the CLI and the benchmarks):
the allocator, and one thread for BLAS (``limit_threads``).

The planners' vectorised passes allocate a few temporaries of 100–300 kB per decision. glibc
serves allocations above its mmap threshold (128 kB by default) with fresh mmap'd pages and
returns them on free, so every decision pays page faults for them (about a quarter of a
placement's time, measured by ``bench/decisions.py``). Raising the threshold and the trim
threshold keeps those blocks on the heap and reuses them. Set ``PIHR_NO_MALLOC_TUNING=1`` to
leave the allocator alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 128 * 1024 * 1024

_tuned = False
_limited = False


def limit_threads() -> bool:
    """One thread for numpy's and scipy's BLAS/OpenMP pools, for good.

    The engine's arrays are small: a BLAS call never gains from threads here, and pools that
    spin on both cores of a machine where two processes run decisions (the simulator's workers,
    the server beside its clients) slowed CC2's L-BFGS-B from 2 ms to 50–65 ms per decision
    (p99, ``bench/pareto.py``). Set ``PIHR_BLAS_THREADS=N`` to allow N."""
    global _limited
    if _limited:
        return True
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a dependency
        return False
    threadpool_limits(int(os.environ.get("PIHR_BLAS_THREADS", "1")))
    _limited = True
    return True


def tune_allocator() -> bool:
    """Raise glibc's mmap and trim thresholds once; False where there is no glibc or it is off."""
    global _tuned
    if _tuned:
        return True
    if os.environ.get("PIHR_NO_MALLOC_TUNING"):
        return False
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    ok = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    _tuned = ok
    return ok

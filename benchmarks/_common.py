"""Benchmark helpers: data location, timing, peak memory."""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]
LMO = REPO.parent / "shared" / "data" / "lmo"
sys.path.insert(0, str(REPO))


def timeit(fn: Callable[[], object], repeat: int = 5, warmup: int = 1) -> float:
    """Median wall time of `fn` in seconds after `warmup` calls."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    return ts[len(ts) // 2]


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def cpu_ticks() -> tuple[int, int]:
    """(all, steal) CPU ticks since boot from /proc/stat ((0, 0) where there is none): the
    share the hypervisor took between two readings says how far timings can be trusted."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return sum(v[:8]), v[7] if len(v) > 7 else 0
    except (OSError, ValueError):
        return 0, 0


def steal_share(before: tuple[int, int], after: tuple[int, int]) -> float:
    """The steal share of the CPU time between two `cpu_ticks` readings (0..1)."""
    return (after[1] - before[1]) / max(1, after[0] - before[0])

"""Process pools over this machine's cores: spawned once per worker count and reused, so that no
process holding torch or Warp threads is forked. Used where the work is numpy/scipy per item (MuJoCo C
trials, the balance's linear programs); a callable sent to a pool must be a module-level function."""

from __future__ import annotations

import os

_POOLS: dict = {}


def usable_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def process_pool(workers: int):
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes, made on first use and kept."""
    if workers not in _POOLS:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        _POOLS[workers] = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    return _POOLS[workers]


def contiguous_shares(n: int, workers: int) -> list[tuple[int, int]]:
    """``workers`` contiguous, about equal, non-empty ranges [a, b) covering range(n)."""
    import numpy as np

    bounds = np.linspace(0, n, max(1, min(workers, n)) + 1).astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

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


def pool_ready(workers: int) -> bool:
    """Whether the pool of ``workers`` processes was made (its processes started or starting)."""
    return workers in _POOLS


def warm_pool(workers: int, ready=os.getpid) -> None:
    """Start the pool of ``workers`` processes now and return at once: each spawned process imports its
    modules (seconds), then runs ``ready()`` (a module-level function: e.g. the imports its later tasks need),
    while the caller goes on (e.g. SymOpt's GPU steps, which leave the other cores idle), so that the first real
    use does not wait for them."""
    pool = process_pool(workers)
    for _ in range(workers):   # a task for each: the executor spawns a process per task while none is idle
        pool.submit(ready)


def contiguous_shares(n: int, workers: int) -> list[tuple[int, int]]:
    """``workers`` contiguous, about equal, non-empty ranges [a, b) covering range(n)."""
    import numpy as np

    bounds = np.linspace(0, n, max(1, min(workers, n)) + 1).astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

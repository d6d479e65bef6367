"""Validation backends behind one small interface, chosen by name in one place (:func:`get_backend`).

A backend simulates a :class:`~.scene.TrialBatch` against one object and returns, per world, the
object's final transform (p, quat xyzw, object frame), whether a hand still touches it (the anchors'
rule), and the object's motion per frame for the worlds asked to be recorded. Two are provided:

- ``newton``: every trial one world of a batched Newton model (:class:`~.scene.BatchedScene`, GPU or CPU);
- ``mujoco-c``: MuJoCo's own C simulator, trial by trial on the CPU (:class:`~.reference.MujocoReference`).

A new backend implements :class:`Backend` and is added to ``BACKENDS``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..pool import contiguous_shares, process_pool, usable_cores
from .scene import ObjectGeometry, SimSettings, TrialBatch


@dataclass
class SimOutput:
    """What a backend returns for a batch of W worlds."""

    poses: np.ndarray  # (W, 7) final object transforms (p, quat xyzw) in the object frame
    contact: np.ndarray  # (W,) bool: some hand geom within contact_tolerance of the object at the end
    motion: dict = field(default_factory=dict)  # {world: (T, 7)} transforms at every frame, start included
    stats: dict = field(default_factory=dict)  # optional: build_seconds (model, solver, graph capture), device_bytes


class Backend(Protocol):
    name: str
    packs_objects: bool  # simulate() also takes a list of objects with trials.object_index (several per call)

    def simulate(self, geometry: ObjectGeometry, trials: TrialBatch, settings: SimSettings, device=None,
                 record=()) -> SimOutput:
        """Run every world of ``trials``; record the object's motion of the worlds in ``record``."""

    def device_name(self, device) -> str:
        """The device the trials ran on, in words, for the report."""

    def task_device(self, device):
        """The device a worker task should be given (Ray): ``device``, or "cpu" for a CPU-only backend."""


class NewtonBackend:
    """Every trial one world of a batched Newton model; ``geometry`` may be a list of objects
    (``trials.object_index``), all in one model. ``stats``: the seconds of building the model and
    solver (and capturing the CUDA graph), and the device memory in use (Warp's memory pool) at the
    end of the run, the scene still alive (0 on the CPU)."""

    name = "newton"
    packs_objects = True

    def simulate(self, geometry, trials, settings, device=None, record=()) -> SimOutput:
        import time

        import warp as wp

        from .scene import BatchedScene

        t0 = time.perf_counter()
        scene = BatchedScene(geometry, trials, settings, device)
        wp.synchronize_device(scene.device)
        build = time.perf_counter() - t0
        out = SimOutput(*scene.run_recorded(record)) if len(record) else SimOutput(*scene.run())
        pooled = scene.device.is_cuda and scene.device.is_mempool_enabled
        used = wp.get_mempool_used_mem_current(scene.device) if pooled else 0
        out.stats = {"build_seconds": build + scene.capture_seconds, "device_bytes": int(used)}
        return out

    def device_name(self, device) -> str:
        import warp as wp

        d = wp.get_device(device)
        return f"{d.alias} ({d.name})"

    def task_device(self, device):
        return device


def _mujoco_slice(geometry, trials, settings, start: int, stop: int, record) -> tuple:
    """Worlds ``start:stop`` of ``trials`` in MuJoCo C (one worker process's share)."""
    from .reference import MujocoReference

    part = trials.slice(start, stop)
    local = [w - start for w in record if start <= w < stop]
    poses, contact, motion = MujocoReference(geometry, trials.sides, settings).run_recorded(part, local)
    return poses, contact, {w + start: m for w, m in motion.items()}


class MujocoCBackend:
    """MuJoCo C, trial by trial, spread over the machine's cores: each worker process builds its own
    model and runs a contiguous share of the worlds. Every trial starts from a reset state, so the
    result does not depend on how the worlds are shared out (bit-identical to one process)."""

    name = "mujoco-c"
    packs_objects = False

    def __init__(self, workers: int | None = None):
        self.workers = workers   # None: every core this process may use

    def _worker_count(self) -> int:
        return self.workers or usable_cores()

    def simulate(self, geometry, trials, settings, device=None, record=()) -> SimOutput:
        n, k = trials.world_count, self._worker_count()
        if k <= 1 or n < 2 * k:
            return SimOutput(*_mujoco_slice(geometry, trials, settings, 0, n, record))
        pool = process_pool(k)
        jobs = [pool.submit(_mujoco_slice, geometry, trials, settings, a, b, tuple(record))
                for a, b in contiguous_shares(n, k)]
        parts = [j.result() for j in jobs]
        motion = {w: m for p in parts for w, m in p[2].items()}
        return SimOutput(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), motion)

    def device_name(self, device) -> str:
        return "cpu (MuJoCo C)"

    def task_device(self, device):
        return "cpu"


BACKENDS: dict[str, Backend] = {b.name: b for b in (NewtonBackend(), MujocoCBackend())}


def get_backend(name: str) -> Backend:
    """The backend called ``name`` (one of ``BACKENDS``); ValueError naming the choices otherwise."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; expected one of {sorted(BACKENDS)}")
    return BACKENDS[name]

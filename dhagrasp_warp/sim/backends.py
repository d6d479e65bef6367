"""Validation backends behind one small interface, chosen by name in one place (:func:`get_backend`).

A backend simulates a :class:`~.scene.TrialBatch` against one object and returns, per world, the
object's final transform (p, quat xyzw, object frame), whether a hand still touches it (the anchors'
rule), and the object's motion per frame for the worlds asked to be recorded. Two are provided:

- ``newton``: every trial one world of a batched Newton model (:class:`~.scene.BatchedScene`, GPU or CPU);
- ``mujoco-c``: MuJoCo's own C simulator, trial by trial on the CPU (:class:`~.reference.MujocoReference`).

A new backend implements :class:`Backend` and is added to ``BACKENDS``.

``prepare`` / ``launch`` / ``result`` split one batch in three so that a run can build the next batch
while the last one simulates (``validate_sets``): the Newton backend builds its model, solver and CUDA
graph on a side stream and queues the simulation without waiting for it; the MuJoCo C backend does the
whole batch in ``launch``. ``simulate`` is the three in a row.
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
    overflow: np.ndarray | None = None  # (W,) bool: the solver ran out of contact / constraint room (None: not known)


class Batch(Protocol):
    """A prepared batch (:meth:`Backend.prepare`)."""

    def launch(self) -> None:
        """Start the simulation (it may run on while the caller goes on)."""

    def result(self) -> SimOutput:
        """Wait for the launched simulation and return its output."""


class Backend(Protocol):
    name: str
    packs_objects: bool  # simulate() also takes a list of objects with trials.object_index (several per call)

    def simulate(self, geometry: ObjectGeometry, trials: TrialBatch, settings: SimSettings, device=None,
                 record=()) -> SimOutput:
        """Run every world of ``trials``; record the object's motion of the worlds in ``record``."""

    def prepare(self, geometry: ObjectGeometry, trials: TrialBatch, settings: SimSettings, device=None) -> Batch:
        """Everything before the simulation of ``trials`` (no motion recording); the caller launches it."""

    def device_name(self, device) -> str:
        """The device the trials ran on, in words, for the report."""

    def clear(self) -> None:
        """Drop what the backend keeps from one batch for the next (the end of a run)."""

    def task_device(self, device):
        """The device a worker task should be given (Ray): ``device``, or "cpu" for a CPU-only backend."""


class _NewtonBatch:
    """A built :class:`~.scene.BatchedScene`: on CUDA its model, solver and graph were made on the backend's
    side stream (so they overlap the simulation queued before them, which that stream does not wait for), and
    it simulates on the device's current stream once that stream has waited for the side stream's work. The
    captured steps are queued by a thread of their own: the driver blocks a host thread whose launch queue is
    full, and the caller's thread is meant to build the next batch meanwhile."""

    def __init__(self, scene, side, build_seconds: float, release=None, make=None):
        self.scene, self.side, self.build_seconds, self.release = scene, side, build_seconds, release
        self._make = make   # with scene None: makes the scene at launch (the one in flight, once its result is read)
        self._queuer, self._error = None, None

    def launch(self) -> None:
        import threading
        import time

        import warp as wp

        if self.scene is None:
            t0 = time.perf_counter()
            self.scene = self._make()
            self.build_seconds += time.perf_counter() - t0
        if self.side is None:
            self.scene.launch()
            return
        stream = wp.get_stream(self.scene.device)
        stream.wait_stream(self.side)

        def queue(pairs: int) -> None:
            self._queuer = threading.Thread(target=self._replay, args=(pairs, stream), daemon=True)
            self._queuer.start()

        self.scene.launch(queue)

    def _replay(self, pairs: int, stream) -> None:
        try:
            self.scene.device.make_current()   # the CUDA context is current per thread
            self.scene.replay(pairs, stream)
        except BaseException as e:   # re-raised by result()
            self._error = e

    def result(self) -> SimOutput:
        import warp as wp

        if self._queuer is not None:
            self._queuer.join()
            self._queuer = None
            if self._error is not None:
                raise self._error
        scene = self.scene
        out = SimOutput(*scene.outputs(), overflow=scene.overflowed())
        pooled = scene.device.is_cuda and scene.device.is_mempool_enabled
        used = wp.get_mempool_used_mem_current(scene.device) if pooled else 0
        out.stats = {"build_seconds": self.build_seconds, "device_bytes": int(used)}
        if self.release is not None:   # the outputs are copies: the scene may take the next batch
            self.release(scene)
        return out


class NewtonBackend:
    """Every trial one world of a batched Newton model; ``geometry`` may be a list of objects
    (``trials.object_index``), all in one model. ``stats``: the host seconds of building the model and
    solver and capturing the CUDA graph, and the device memory in use (Warp's memory pool) at the
    end of the run, the scene still alive (0 on the CPU)."""

    name = "newton"
    packs_objects = True
    IDLE_SCENES = 2   # finished scenes kept for reuse (each holds a model, solver and graph: GPU memory)

    def __init__(self, reuse: bool = True):
        # device -> the side stream batches are prepared on (CUDA); a high-priority one (-1) built no faster
        # beside a running simulation (one H100, 2026-12-25), so it has CUDA's default priority
        self._side = {}
        # ``reuse``: a batch of the same layout as a finished one (scene_layout: the same objects per world, e.g. the
        # next grasps of one object) takes that scene, rewritten (BatchedScene.rewrite), instead of a new build. One
        # of the layout of a scene in flight (prepared, its result not read): on the CPU, where nothing runs beside
        # the host, it waits for that scene and rewrites it at launch, after the caller has read the last result;
        # on CUDA it builds a second scene on the side stream while the first simulates (waiting serialised the
        # rewrites with the simulations: at 1,024 worlds on one H100, 2026-12-25, 8 rewrites made a sweep 1.2x
        # slower), so a run of one layout builds two scenes and rewrites them in turn
        self.reuse, self._idle, self._busy = reuse, [], []   # idle: (device alias, scene), newest last; busy: scenes
        self.builds = self.rewrites = 0   # batches prepared by a new build / by a rewritten scene (for benchmarks)

    def simulate(self, geometry, trials, settings, device=None, record=()) -> SimOutput:
        if not len(record):
            batch = self.prepare(geometry, trials, settings, device)
            batch.launch()
            out = batch.result()
            self._idle = [(a, s) for a, s in self._idle if s is not batch.scene]   # one batch: nothing kept
            return out
        import time

        import warp as wp

        from .scene import BatchedScene

        t0 = time.perf_counter()
        scene = BatchedScene(geometry, trials, settings, device)
        wp.synchronize_device(scene.device)
        build = time.perf_counter() - t0
        out = SimOutput(*scene.run_recorded(record), overflow=scene.overflowed())
        out.stats = {"build_seconds": build, "device_bytes": 0}
        return out

    def prepare(self, geometry, trials, settings, device=None) -> _NewtonBatch:
        import contextlib
        import time

        import warp as wp

        from .scene import BatchedScene, scene_layout

        d = wp.get_device(device)
        side = None
        if d.is_cuda:
            if d.alias not in self._side:
                self._side[d.alias] = wp.Stream(d)
            side = self._side[d.alias]
        layout = scene_layout(geometry, trials, settings) if self.reuse else None

        def make():
            scene = self._take(d.alias, layout) if self.reuse else None
            # sync_enter=False: the side stream does not wait for the simulation already queued (Warp's default
            # makes it wait, and the build's host reads then wait for that simulation too)
            with wp.ScopedStream(side, sync_enter=False) if side is not None else contextlib.nullcontext():
                if scene is not None:
                    scene.rewrite(geometry, trials)
                    self.rewrites += 1
                else:
                    scene = BatchedScene(geometry, trials, settings, d)
                    scene.capture()
                    self.builds += 1
            if self.reuse:
                self._busy.append(scene)
            return scene

        release = self._give if self.reuse else None
        idle = any(a == d.alias and s.layout == layout for a, s in self._idle)
        in_flight = any(s.device.alias == d.alias and s.layout == layout for s in self._busy)
        if self.reuse and side is None and not idle and in_flight:
            return _NewtonBatch(None, side, 0.0, release, make)   # made at launch, from the scene in flight
        t0 = time.perf_counter()
        scene = make()
        return _NewtonBatch(scene, side, time.perf_counter() - t0, release)

    def clear(self) -> None:
        self._idle, self._busy = [], []

    def _take(self, alias: str, layout):
        """An idle scene of ``layout`` on the device, taken out of the pool (None: none)."""
        for k, (a, scene) in enumerate(self._idle):
            if a == alias and scene.layout == layout:
                return self._idle.pop(k)[1]
        return None

    def _give(self, scene) -> None:
        """A scene whose result was read, kept for the next batch of its layout (the oldest dropped)."""
        self._busy = [s for s in self._busy if s is not scene]
        self._idle = (self._idle + [(scene.device.alias, scene)])[-self.IDLE_SCENES:]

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


class _EagerBatch:
    """A batch that does all its work in :meth:`launch` (a backend without asynchronous runs)."""

    def __init__(self, run):
        self.run, self.out = run, None

    def launch(self) -> None:
        self.out = self.run()

    def result(self) -> SimOutput:
        return self.out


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

    def prepare(self, geometry, trials, settings, device=None) -> "_EagerBatch":
        return _EagerBatch(lambda: self.simulate(geometry, trials, settings, device))

    def device_name(self, device) -> str:
        return "cpu (MuJoCo C)"

    def clear(self) -> None:
        pass

    def task_device(self, device):
        return "cpu"


BACKENDS: dict[str, Backend] = {b.name: b for b in (NewtonBackend(), MujocoCBackend())}


def get_backend(name) -> Backend:
    """The backend called ``name`` (one of ``BACKENDS``), or ``name`` itself if it is a backend (e.g.
    ``NewtonBackend(reuse=False)``); ValueError naming the choices otherwise."""
    if not isinstance(name, str) and hasattr(name, "prepare"):
        return name
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; expected one of {sorted(BACKENDS)}")
    return BACKENDS[name]

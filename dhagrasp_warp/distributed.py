"""Scale-out on Ray: one object (or chunk of grasps) per Ray task, results streamed to disk by the driver.

``--ray [ADDRESS]`` on the SymOpt, seed and validation commands lands here: this module connects to
Ray and streams tasks (:func:`init_ray`, :func:`task_resources`, :func:`stream`); the object runner
(:mod:`dhagrasp_warp.runner`) runs any pipeline's per-object job as Ray tasks with them, and
:func:`validate_ray` runs validation chunks. Each task runs the same per-object function as the
single-process loop on one GPU (``num_gpus=1``) when the device is CUDA, one CPU core otherwise, and
returns its arrays; the driver writes each result atomically as it arrives, in the single-process
layout. So a lost worker (once Ray's retries are spent) or a killed
driver loses only unfinished tasks, and rerunning the same command does only what is missing.
Seed and validation inputs are shipped from the driver by Ray; a SymOpt task loads its own source
(the same paths on every node); outputs exist only on the driver's disk. See docs/scale-out.md.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from .store.atomic import atomic_write_npz

LOCAL = "local"


class TaskFailures(RuntimeError):
    """Some tasks failed (worker lost, or an error in the task); everything else was written.

    ``failed`` maps each unfinished key (object code, or (code, first row)) to its error text."""

    def __init__(self, failed: dict, what: str):
        self.failed = failed
        first = next(iter(failed.items()))
        super().__init__(f"{len(failed)} {what} failed (first: {first[0]}: {first[1]}); the others were written: "
                         f"rerun the same command to do only the missing ones")


def init_ray(address: str | None = LOCAL, num_cpus: int | None = None, num_gpus: int | None = None) -> None:
    """Connect to Ray: ``"local"`` (or None) starts one on this machine with all its cores and GPUs
    (or ``num_cpus`` / ``num_gpus``); anything else is a cluster address ("auto", "ray://host:10001")."""
    try:
        import ray
    except ImportError as e:
        raise ValueError("--ray needs the ray package: pip install 'dhagrasp-warp[ray]'") from e
    if ray.is_initialized():
        return
    if address in (None, LOCAL):
        ray.init(num_cpus=num_cpus, num_gpus=num_gpus, include_dashboard=False, log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)


def task_resources(device: str | None) -> tuple[dict, str | None]:
    """Ray options and the device a task runs on: one GPU (seen as cuda:0 inside the task) for a CUDA
    device, or for ``None`` where the cluster has GPUs; one CPU core otherwise."""
    import ray

    gpus = ray.cluster_resources().get("GPU", 0)
    if device is None:
        device = "cuda" if gpus else "cpu"
    if str(device).startswith("cuda"):
        if gpus < 1:
            raise ValueError(f"device {device!r} asks for GPUs but the Ray cluster has none "
                             f"(resources: {ray.cluster_resources()}); use --device cpu")
        return {"num_gpus": 1, "num_cpus": 1}, "cuda:0"
    return {"num_cpus": 1}, "cpu"


def stream(submit: Callable, items: Iterable, max_in_flight: int = 256) -> Iterator[tuple]:
    """Run ``submit(item) -> ObjectRef`` on every item, at most ``max_in_flight`` unfinished at once;
    yield ``(item, result, None)`` or ``(item, None, error text)`` as each task finishes."""
    import ray
    from ray.exceptions import RayError

    items, pending = iter(items), {}
    while True:
        for item in items:
            pending[submit(item)] = item
            if len(pending) >= max_in_flight:
                break
        if not pending:
            return
        (ref,), _ = ray.wait(list(pending), num_returns=1)
        item = pending.pop(ref)
        try:
            yield item, ray.get(ref), None
        except RayError as e:
            yield item, None, f"{type(e).__name__}: {str(e).strip().splitlines()[-1] if str(e).strip() else ''}"


def cancel_pending(refs) -> None:
    """Cancel the unfinished Ray tasks ``refs``."""
    import ray

    for ref in refs:
        ray.cancel(ref, force=True)


# -------------------------------------------------------------------------------------- validation

def _validate_task(gs, frictions, settings, device, max_worlds: int, backend: str) -> dict:
    """Validate one chunk of one object's grasps (``gs.rows``); returns the per-trial arrays (file rows)."""
    from .sim.validate import validate_sets

    r = validate_sets([gs], frictions, settings, device, max_worlds, backend)
    return {"grasp_index": r.grasp_index, "displacement": r.displacement, "rotation_deg": r.rotation_deg,
            "contact": r.contact, "device": np.array(r.device), "seconds": np.array(r.wall_time)}


def validation_parts(out, frictions, settings, backend: str, limit, chunk: int) -> Path:
    """The folder of finished chunks, named by a hash of everything that changes their results."""
    key = json.dumps([list(map(float, frictions)), asdict(settings), backend, limit, chunk], sort_keys=True)
    return Path(out) / f"parts-{hashlib.sha1(key.encode()).hexdigest()[:10]}"


def validate_ray(folder, out, frictions, settings=None, device=None, max_worlds: int = 4096,
                 limit: int | None = None, backend: str = "newton", chunk: int = 64, progress: bool = True,
                 max_retries: int = 3, max_in_flight: int = 256):
    """:func:`~dhagrasp_warp.sim.validate.validate_dataset` with one Ray task per ``chunk`` grasps of an
    object. Each finished chunk is written to ``<out>/parts-<hash>/<code>.<first row>.npz`` (atomically);
    a rerun validates only the missing chunks. Returns the merged ``ValidationResult`` in dataset order
    (object, then chunk); its ``wall_time`` is the sum of the chunks' task times (device seconds, so
    trials/s is the rate of one device). Raises :class:`TaskFailures` if any chunk failed."""
    import ray
    from tqdm import tqdm

    from .sim.scene import SimSettings
    from .sim.validate import ValidationResult, read_dataset

    settings = settings or SimSettings()
    frictions = np.asarray(frictions, np.float64)
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1 grasps, got {chunk}")
    parts = validation_parts(out, frictions, settings, backend, limit, chunk)
    sets = read_dataset(folder)
    keys = [(gs.code, a) for gs in sets for a in range(0, len(gs.right_pose[:limit]), chunk)]
    by_code = {gs.code: gs for gs in sets}

    def piece(code, a):
        gs = by_code[code]
        return gs.rows(slice(a, min(a + chunk, len(gs.right_pose[:limit]))))  # poses, squeeze, file rows

    path = lambda code, a: parts / f"{code}.{a}.npz"  # noqa: E731
    todo = [k for k in keys if not path(*k).is_file()]
    from .sim.backends import get_backend

    options, task_device = task_resources(get_backend(backend).task_device(device))
    task = ray.remote(_validate_task).options(max_retries=max_retries, **options)
    submit = lambda k: task.remote(piece(*k), frictions, settings, task_device, max_worlds, backend)  # noqa: E731
    failed = {}
    with tqdm(total=len(todo), desc="chunks", unit="chunk", disable=not progress) as bar:
        for k, result, error in stream(submit, todo, max_in_flight):
            bar.update(1)
            if error is not None:
                failed[k] = error
            else:
                atomic_write_npz(path(*k), **result)
    if failed:
        raise TaskFailures(failed, "chunks")
    loaded = [dict(np.load(path(*k), allow_pickle=False)) for k in keys]
    codes = [code for (code, _), p in zip(keys, loaded) for _ in p["grasp_index"]]
    cat = lambda name: np.concatenate([p[name] for p in loaded])  # noqa: E731
    return ValidationResult(codes, cat("grasp_index"), frictions, cat("displacement"), cat("rotation_deg"),
                            cat("contact"), settings, float(sum(p["seconds"] for p in loaded)),
                            f"{loaded[0]['device']} (Ray, {len(loaded)} tasks)")

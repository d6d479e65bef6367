"""Validation on Ray: one task per chunk of one object's grasps, each chunk written to disk by the driver.

``python -m dhagrasp_warp.validate DATASET --ray [ADDRESS]`` lands here. The Ray plumbing (connecting,
task resources, streaming results) is the generic :mod:`dhagrasp_warp.distributed`; this module adds
only what is validation's own: the chunk task, the folder of finished chunks and the merge into one
:class:`~dhagrasp_warp.sim.validate.ValidationResult`. See docs/scale-out.md.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..distributed import TaskFailures, stream, task_resources
from ..store.atomic import atomic_write_npz
from .backends import get_backend
from .scene import SimSettings
from .validate import ValidationResult, part_overflow, read_dataset, validate_sets


def _validate_task(gs, frictions, settings, device, max_worlds: int, backend: str) -> dict:
    """Validate one chunk of one object's grasps (``gs.rows``); returns the per-trial arrays (file rows)."""
    r = validate_sets([gs], frictions, settings, device, max_worlds, backend)
    return {"grasp_index": r.grasp_index, "displacement": r.displacement, "rotation_deg": r.rotation_deg,
            "contact": r.contact, "overflow": r.overflow, "device": np.array(r.device),
            "seconds": np.array(r.wall_time)}


def validation_parts(out, frictions, settings, backend: str, limit, chunk: int) -> Path:
    """The folder of finished chunks, named by a hash of everything that changes their results."""
    key = json.dumps([list(map(float, frictions)), asdict(settings), backend, limit, chunk], sort_keys=True)
    return Path(out) / f"parts-{hashlib.sha1(key.encode()).hexdigest()[:10]}"


def validate_ray(folder, out, frictions, settings=None, device=None, max_worlds: int = 4096,
                 limit: int | None = None, backend: str = "newton", chunk: int = 64, progress: bool = True,
                 max_retries: int = 3, max_in_flight: int = 256) -> ValidationResult:
    """:func:`~dhagrasp_warp.sim.validate.validate_dataset` with one Ray task per ``chunk`` grasps of an
    object. Each finished chunk is written to ``<out>/parts-<hash>/<code>.<first row>.npz`` (atomically);
    a rerun validates only the missing chunks. Returns the merged ``ValidationResult`` in dataset order
    (object, then chunk); its ``wall_time`` is the sum of the chunks' task times (device seconds, so
    trials/s is the rate of one device). Raises :class:`~dhagrasp_warp.distributed.TaskFailures` if
    any chunk failed."""
    import ray
    from tqdm import tqdm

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
    overflow = np.concatenate([part_overflow(p) for p in loaded])
    return ValidationResult(codes, cat("grasp_index"), frictions, cat("displacement"), cat("rotation_deg"),
                            cat("contact"), settings, float(sum(p["seconds"] for p in loaded)),
                            f"{loaded[0]['device']} (Ray, {len(loaded)} tasks)", overflow=overflow)

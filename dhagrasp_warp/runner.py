"""The one object runner: a pipeline supplies a *job* (its per-object function), the runner does the
rest, in one process (with a progress bar) or as one Ray task per object (``ray=True``, after
:func:`dhagrasp_warp.distributed.init_ray`), and writes every result through the
:class:`~dhagrasp_warp.store.writer.DatasetWriter` as it arrives.

A job is a picklable object (a frozen dataclass of its settings) with two methods:

- ``setup(device)`` -> state: what every object needs and is built once per process (the hands);
- ``__call__(item, state, device, progress)`` -> ``(obj, arrays, entry)``: one object, or raises
  one of :data:`BAD_INPUT` for bad input.

So a new pipeline is Ray-able without new code. A job that can also do several objects at once (one
batch over many objects) adds ``run_many(items, state, device, progress)`` -> one ``(obj, arrays,
entry)`` or bad-input exception per item, and :func:`run_groups` runs it group after group (in one
process, or one Ray task per group). Resume is the writer's: finished objects are not
run again. A lost Ray worker (once Ray's retries are spent) leaves its object unfinished; the run
goes on, and :class:`~dhagrasp_warp.distributed.TaskFailures` says which (raise it after writing the
manifest).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable, Iterable

from tqdm import tqdm

from .distributed import TaskFailures, cancel_pending, stream, task_resources
from .store.errors import DatasetError
from .store.writer import DatasetWriter

#: The errors a job raises for bad input: with ``skip_bad`` the object is listed as skipped.
BAD_INPUT = (DatasetError, ValueError, OSError)

__all__ = ["BAD_INPUT", "RunResult", "TaskFailures", "run_groups", "run_objects"]


@dataclass
class RunResult:
    """What a run did: the codes written, the objects skipped for bad input ({code, reason}) and the
    Ray tasks that failed (code -> error text)."""

    written: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: dict = field(default_factory=dict)

    def raise_failures(self) -> None:
        if self.failed:
            raise TaskFailures(self.failed, "objects")


@functools.lru_cache(maxsize=1)
def _worker_state(job, device: str):
    """A Ray worker's state, built once per job and device (Ray reuses workers)."""
    return job.setup(device)


def _ray_task(job, item, device: str):
    """One object on a Ray worker: ``(obj, arrays, entry)``, or the bad-input message as a string."""
    try:
        return job(item, _worker_state(job, device), device, False)
    except BAD_INPUT as e:
        return str(e)


def run_objects(items: Iterable, job, writer: DatasetWriter, device: str = "cpu", *, skip_bad: bool = False,
                progress: bool = True, ray: bool = False, code: Callable = lambda item: item.code,
                postfix: str | None = None, max_retries: int = 3, max_in_flight: int = 256) -> RunResult:
    """Run ``job`` on every unfinished item and write each result with ``writer``; ``postfix`` names
    an entry key shown on the progress bar. Bad input raises unless ``skip_bad``."""
    todo = writer.todo(items, code)
    result = RunResult()
    bar = tqdm(total=len(todo), desc="objects", unit="obj", disable=not progress)

    def done(item, out):   # a job returns (object, arrays, entry) or (object, arrays, entry, extra files)
        writer.write(code(item), *out)
        result.written.append(code(item))
        if postfix:
            bar.set_postfix({postfix: out[2][postfix]})

    with bar:
        if not ray:
            state = job.setup(device)
            for item in todo:
                try:
                    out = job(item, state, device, progress)
                except BAD_INPUT as e:
                    if not skip_bad:
                        raise
                    result.skipped.append({"code": code(item), "reason": str(e)})
                else:
                    done(item, out)
                bar.update(1)
            return result
        import ray as ray_module

        options, task_device = task_resources(device)
        task = ray_module.remote(_ray_task).options(max_retries=max_retries, **options)
        refs = []

        def submit(item):
            refs.append(task.remote(job, item, task_device))
            return refs[-1]

        for item, out, error in stream(submit, todo, max_in_flight):
            bar.update(1)
            if error is not None:
                result.failed[code(item)] = error
            elif isinstance(out, str):
                if not skip_bad:
                    cancel_pending(refs)
                    raise DatasetError(out)
                result.skipped.append({"code": code(item), "reason": out})
            else:
                done(item, out)
    return result


def _ray_group_task(job, group: list, device: str) -> list:
    """One group on a Ray worker: per item ``(obj, arrays, entry)`` or its bad-input message as a string."""
    outs = job.run_many(group, _worker_state(job, device), device, False)
    return [str(out) if isinstance(out, Exception) else out for out in outs]


def run_groups(items: Iterable, job, writer: DatasetWriter, device: str, size: int, *, skip_bad: bool = False,
               progress: bool = True, code: Callable = lambda item: item.code, postfix: str | None = None,
               fixed: bool = False, ray: bool = False, max_retries: int = 3, max_in_flight: int = 256) -> RunResult:
    """``size`` items at a time through ``job.run_many``, in this process or as one Ray task per group
    (``ray=True``, after :func:`dhagrasp_warp.distributed.init_ray`: each task one GPU with a CUDA device,
    else one core; the same results); each item is written, atomically, as soon as its group is done, so a
    killed run loses at most the groups in progress. Groups are ``size`` consecutive unfinished items, or
    with ``fixed`` consecutive items of ``items`` itself, a group running again while any of its items is
    unfinished (only those are written): for jobs whose results depend on the group (one random stream
    per batch), a rerun after a kill redoes the same groups. A failed Ray task fails its group's items."""
    if size < 1:
        raise ValueError(f"group size must be >= 1, got {size}")
    items = list(items)
    todo = writer.todo(items, code)
    pending = {code(item) for item in todo}
    result = RunResult()
    source = items if fixed else todo
    groups = [g for g in (source[k:k + size] for k in range(0, len(source), size))
              if any(code(item) in pending for item in g)]
    refs = []

    def take(group, outs, bar):
        for item, out in zip(group, outs):
            if code(item) not in pending:
                continue
            if isinstance(out, (Exception, str)):
                if not skip_bad:
                    if refs:
                        cancel_pending(refs)
                    raise out if isinstance(out, Exception) else DatasetError(out)
                result.skipped.append({"code": code(item), "reason": str(out)})
            else:
                writer.write(code(item), *out)
                result.written.append(code(item))
                if postfix:
                    bar.set_postfix({postfix: out[2][postfix]})
            bar.update(1)

    with tqdm(total=len(todo), desc="objects", unit="obj", disable=not progress) as bar:
        if not ray:
            state = job.setup(device)
            for group in groups:
                take(group, job.run_many(group, state, device, progress), bar)
            return result
        import ray as ray_module

        options, task_device = task_resources(device)
        task = ray_module.remote(_ray_group_task).options(max_retries=max_retries, **options)

        def submit(group):
            refs.append(task.remote(job, group, task_device))
            return refs[-1]

        for group, outs, error in stream(submit, groups, max_in_flight):
            if error is None:
                take(group, outs, bar)
                continue
            for item in group:
                if code(item) in pending:
                    result.failed[code(item)] = error
                    bar.update(1)
    return result

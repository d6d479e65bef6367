"""Scale-out on Ray: one object (or chunk of grasps) per Ray task, results streamed to disk by the driver.

``--ray [ADDRESS]`` on the SymOpt, seed and validation commands lands here: this module connects to
Ray and streams tasks (:func:`init_ray`, :func:`task_resources`, :func:`stream`); the object runner
(:mod:`dhagrasp_warp.runner`) runs any pipeline's per-object job as Ray tasks with them, and
:mod:`dhagrasp_warp.sim.distributed` runs validation chunks; this module imports no pipeline. Each
task runs the same per-object function as the single-process loop on one GPU (``num_gpus=1``) when
the device is CUDA, one CPU core otherwise, and returns its arrays; the driver writes each result atomically as it arrives, in the single-process
layout. So a lost worker (once Ray's retries are spent) or a killed
driver loses only unfinished tasks, and rerunning the same command does only what is missing.
Seed and validation inputs are shipped from the driver by Ray; a SymOpt task loads its own source
(the same paths on every node); outputs exist only on the driver's disk. See docs/scale-out.md.
"""

from __future__ import annotations

from typing import Callable, Iterable, Iterator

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
    """Cancel those of the Ray tasks ``refs`` whose results are not ready. A task whose result is ready
    may still be completing in Ray's bookkeeping, and force-cancelling it then aborts the driver (Ray
    2.61: "Check failed: it != submissible_tasks_.end() Tried to complete task that was not pending",
    seen in tests/test_distributed.py's bad-input run), so finished tasks are left alone."""
    import ray

    refs = list(refs)
    if not refs:
        return
    _, pending = ray.wait(refs, num_returns=len(refs), timeout=0, fetch_local=False)
    for ref in pending:
        ray.cancel(ref, force=True)

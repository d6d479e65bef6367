"""The SymOpt dataset driver: sources in, a resumable dual-hand dataset folder out.

Per object the :class:`~dhagrasp_warp.store.writer.DatasetWriter` writes ``objects/<code>.obj`` (the
normalised mesh), then ``grasps/<code>.npz``, then ``grasps/<code>.json`` (its manifest entry), each
atomically; an object is finished when its JSON exists. A rerun skips finished objects, so a kill
loses at most the object in progress, and the manifest is always rebuilt from the per-object entries.
The loop (local or Ray) is the object runner's (:mod:`dhagrasp_warp.runner`); this module supplies
SymOpt's per-object job and its sources.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from tqdm import tqdm

from ..demo import demo_objects
from ..dual_hands import DualHands
from ..objects import load_object
from ..balance import warm_balance_pool
from ..store.layout import TRAJECTORIES
from ..runner import BAD_INPUT, run_groups, run_objects
from ..seed import load_demo_seeds
from ..store.dexgraspnet import read_dexgraspnet
from ..store.errors import DatasetError
from ..store.layout import mesh_relpath, versions
from ..store.meshes import MESH_SUFFIXES, find_mesh  # noqa: F401 (MESH_SUFFIXES: re-exported)
from ..store.reader import Dataset, check_poses
from ..store.writer import DatasetWriter
from .core import SymOptConfig, pair_total, symopt_object
from .stream import symopt_objects


@dataclass
class Source:
    """One object's right-hand grasps: ``load()`` -> (ObjectMesh, right_pose (N, 31), scale (N,))."""

    code: str
    load: Callable[[], tuple]
    origin: str = ""


@dataclass
class RunReport:
    """What a run did: per-object entries, skipped objects, totals, objects that kept nothing."""

    objects: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    totals: dict = field(default_factory=dict)
    wall_time: float = 0.0
    empty: list = field(default_factory=list)


@dataclass(frozen=True)
class SymOptJob:
    """SymOpt's per-object job for the object runner (:mod:`dhagrasp_warp.runner`)."""

    cfg: SymOptConfig
    record: tuple[int, int] = (0, 0)   # (every, K): write trajectories/<code>.npz of the first K pairs
    sync_every: int = 1                # the stream's host syncs (run_many; the same results for any value)
    workers: int = 1                   # processes for the balance's linear programs (the same results)
    hand_grid: float | None = None     # the hand links' grid step (m; None: the device's; the same results)

    def setup(self, device: str) -> DualHands:
        if self.workers > 1 and str(device).startswith("cuda"):
            warm_balance_pool(self.workers)   # the balance's processes start beside the GPU work, not when first needed
        return DualHands.build(self.cfg.hand_points, device, self.cfg.seed, grid_spacing=self.hand_grid or "auto")

    def load(self, src: Source) -> tuple:
        """One source's (object, right_pose (N, 31), scale (N,)), checked; bad input raises."""
        obj, right_pose, scale = src.load()
        right_pose = check_poses(right_pose, f"object {src.code} ({src.origin})")
        scale = np.asarray(scale, dtype=np.float64)
        if len(right_pose) == 0:
            raise DatasetError(f"object {src.code} ({src.origin}): no grasps")
        return obj, right_pose, scale

    def __call__(self, src: Source, hands: DualHands, device: str, progress: bool = False):
        """Load one source and run SymOpt on it -> (object, arrays, manifest entry); bad input raises."""
        obj, right_pose, scale = self.load(src)
        t0 = time.perf_counter()
        with tqdm(total=pair_total(scale, self.cfg), desc=src.code, unit="pair", leave=False,
                  disable=not progress) as bar:
            trajectory = {}
            arrays, counts, plane = symopt_object(obj, right_pose, scale, hands, self.cfg, device,
                                                  progress=bar.update, record=self.record, trajectory_out=trajectory,
                                                  stage=bar.set_postfix_str,  # the steps after the last pair
                                                  workers=self.workers)
        return obj, arrays, _entry(src, obj, counts, plane, time.perf_counter() - t0), {TRAJECTORIES: trajectory}

    def run_many(self, srcs: list[Source], hands: DualHands, device: str, progress: bool = False) -> list:
        """SymOpt on several sources at once, their pairs optimised in one stream
        (:func:`~dhagrasp_warp.symopt.stream.symopt_objects`): per source (object, arrays, entry) as
        ``__call__`` gives it, or the bad-input exception its loading or preparation raised."""
        out, loaded = [None] * len(srcs), []
        for k, src in enumerate(srcs):
            try:
                loaded.append((k, self.load(src)))
            except BAD_INPUT as e:
                out[k] = e
        results = symopt_objects([x for _, x in loaded], hands, self.cfg, device, bad=BAD_INPUT, record=self.record,
                                 sync_every=self.sync_every, workers=self.workers)
        for (k, (obj, _, _)), res in zip(loaded, results):
            if isinstance(res, Exception):
                out[k] = res
            else:
                arrays, counts, plane, seconds, trajectory = res
                out[k] = (obj, arrays, _entry(srcs[k], obj, counts, plane, seconds), {TRAJECTORIES: trajectory})
        return out


def _entry(src: Source, obj, counts: dict, plane, seconds: float) -> dict:
    """An object's manifest entry."""
    return {"code": src.code, "mesh": mesh_relpath(src.code), "source": src.origin,
            "category": getattr(obj, "category", None), **counts, "mirror_plane": plane.to_json(), "seconds": seconds}


def symopt_writer(out: str | Path, cfg: SymOptConfig, inputs: dict | None = None, input_paths=(),
                  force: bool = False, retry_empty: bool = False) -> DatasetWriter:
    """The writer of a SymOpt dataset folder (applies the output rule at once)."""
    return DatasetWriter(out, "dual-hand", "symopt", config=cfg.to_json(), inputs=inputs or {},
                         input_paths=input_paths, force=force, retry_empty=retry_empty, count_key="kept")


def run_symopt(sources: Iterable[Source], out: str | Path, cfg: SymOptConfig, device: str = "cpu",
               skip_bad: bool = False, inputs: dict | None = None, progress: bool = True, *,
               input_paths=(), force: bool = False, retry_empty: bool = False, ray: bool = False,
               max_retries: int = 3, max_in_flight: int = 256, record: tuple[int, int] = (0, 0),
               stream_objects: int = 1, sync_every: int = 1, workers: int = 1,
               hand_grid: float | None = None) -> RunReport:
    """Run SymOpt on every source and write the dataset folder ``out`` (resuming a previous run).
    ``record = (every, K)``: also write ``trajectories/<code>.npz``, every ``every``-th step of the
    first K pairs of each object (what ``scenes export --trajectory`` and the viewer play back).

    ``ray``: one Ray task per unfinished object (call :func:`dhagrasp_warp.distributed.init_ray`
    first); raises :class:`~dhagrasp_warp.distributed.TaskFailures` after writing the manifest of
    what finished if any task failed. ``force`` / ``retry_empty``: see :class:`DatasetWriter`.

    ``stream_objects`` > 1: that many objects at a time are prepared and their pairs optimised together
    in one stream of full batches (:mod:`dhagrasp_warp.symopt.stream`; the same results), in this process
    or, with ``ray``, one Ray task per group of objects, the host learning which pairs stopped once every ``sync_every`` steps
    (:func:`~dhagrasp_warp.symopt.stream.optimise_stream`; the same results for any value). ``workers``:
    processes for the balance's linear programs of each object (spawned: a script that calls this with
    ``workers`` > 1 needs the ``if __name__ == "__main__":`` guard; the same results for any number). ``hand_grid``:
    the step (m) of the hand links' distance grids (default: the device's, ``dual_hands.hand_grid_spacing``; the same
    results for any step, a finer one building longer once a process and querying fewer links in E_phh)."""
    sources = list(sources)
    paths = [*input_paths, *(s.origin for s in sources if s.origin and Path(s.origin).exists())]
    writer = symopt_writer(out, cfg, inputs, paths, force, retry_empty)
    start = time.perf_counter()
    if stream_objects > 1:
        job = SymOptJob(cfg, record, sync_every, 1 if ray else workers, hand_grid)   # a Ray task has one core
        result = run_groups(sources, job, writer, device, stream_objects, skip_bad=skip_bad, progress=progress,
                            postfix="kept", ray=ray, max_retries=max_retries, max_in_flight=max_in_flight)
    else:
        job = SymOptJob(cfg, record, workers=1 if ray else workers, hand_grid=hand_grid)   # a Ray task has one core
        result = run_objects(sources, job, writer, device, skip_bad=skip_bad, progress=progress, ray=ray,
                             postfix="kept", max_retries=max_retries, max_in_flight=max_in_flight)
    report = finish_run(writer, RunReport(skipped=result.skipped), device, time.perf_counter() - start,
                        "Ray tasks" if ray else None)
    result.raise_failures()
    return report


def finish_run(writer: DatasetWriter, report: RunReport, device: str, wall_time: float,
               note: str | None = None) -> RunReport:
    """Rebuild the manifest from the per-object entries on disk, fill ``report``'s totals, return it."""
    report.objects = writer.entries()
    report.wall_time = wall_time
    report.empty = writer.empty(report.objects)
    keys = ("sources", "sources_dropped", "proposals", "discarded", "optimised", "kept")
    report.totals = {k: int(sum(o[k] for o in report.objects)) for k in keys}
    if any("stalled" in o for o in report.objects):   # the stall test was on (SymOptConfig.stall_steps)
        report.totals["stalled"] = int(sum(o.get("stalled", 0) for o in report.objects))
    seconds = sum(o["seconds"] for o in report.objects)
    report.totals["proposals_per_s"] = report.totals["proposals"] / seconds if seconds > 0 else 0.0
    kept = report.totals["kept"]
    report.totals["mean_steps"] = sum(o["mean_steps"] * o["kept"] for o in report.objects) / kept if kept else 0.0
    writer.finish(versions=versions(), device=device, totals=report.totals, wall_time=report.wall_time,
                  skipped=report.skipped, objects=report.objects)
    return report


def demo_sources(codes: list[str] | None = None) -> list[Source]:
    """The built-in demo objects with their shipped seed grasps."""
    seeds = load_demo_seeds()
    objs = {o.code: o for o in demo_objects()}
    return [Source(c, (lambda c=c: (objs[c], seeds[c]["right_pose"], seeds[c]["scale"])), "built-in demo set")
            for c in (codes or list(objs)) if _known(c, objs, "demo set")]


def dataset_sources(folder: str | Path, codes: list[str] | None = None) -> list[Source]:
    """Right-hand grasps of a dataset folder in the project's format."""
    ds = Dataset(folder)

    def load(code):
        g = ds.grasps(code)
        return ds.load_object(code), g["right_pose"], g["scale"]

    return [Source(c, (lambda c=c: load(c)), str(folder)) for c in (codes or ds.codes) if _known(c, ds.objects, folder)]


def dexgraspnet_sources(grasp_dir: str | Path, mesh_root: str | Path, trust_pickle: bool, hand,
                        codes: list[str] | None = None) -> list[Source]:
    """A folder of DexGraspNet ``<code>.npy`` files and a mesh folder (meshdata layout or flat)."""
    files = {p.stem: p for p in sorted(Path(grasp_dir).glob("*.npy"))}
    if not files:
        raise DatasetError(f"{grasp_dir}: no grasp files (*.npy) found")

    def load(code):
        pose, scale = read_dexgraspnet(files[code], hand, trust_pickle)
        return load_object(find_mesh(mesh_root, code)), pose, scale

    return [Source(c, (lambda c=c: load(c)), str(files[c])) for c in (codes or list(files)) if _known(c, files, grasp_dir)]


def _known(code: str, known, where) -> bool:
    if code not in known:
        raise DatasetError(f"object {code!r} is not in {where}")
    return True

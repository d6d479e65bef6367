"""The SymOpt dataset driver: sources in, a resumable dual-hand dataset folder out.

Per object it writes ``objects/<code>.obj`` (the normalised mesh), then ``grasps/<code>.npz``, then
``grasps/<code>.json`` (its manifest entry), each atomically; an object is finished when its JSON
exists. A rerun skips finished objects, so a kill loses at most the object in progress, and the
manifest is always rebuilt from the per-object entries.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from tqdm import tqdm

from ..dataset import DatasetError, atomic_save_npz, atomic_write_text, check_poses, versions, write_manifest
from ..objects import write_object
from ..dual_hands import DualHands
from .core import SymOptConfig, pair_total, symopt_object


@dataclass
class Source:
    """One object's right-hand grasps: ``load()`` -> (ObjectMesh, right_pose (N, 31), scale (N,))."""

    code: str
    load: Callable[[], tuple]
    origin: str = ""


@dataclass
class RunReport:
    """What a run did: per-object entries, skipped objects, totals."""

    objects: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    totals: dict = field(default_factory=dict)
    wall_time: float = 0.0


def _entry_path(out: Path, code: str) -> Path:
    return out / "grasps" / f"{code}.json"


def run_symopt(sources: Iterable[Source], out: str | Path, cfg: SymOptConfig, device: str = "cpu",
               skip_bad: bool = False, inputs: dict | None = None, progress: bool = True) -> RunReport:
    """Run SymOpt on every source and write the dataset folder ``out`` (resuming a previous run)."""
    out = Path(out)
    sources = list(sources)
    report = RunReport()
    start = time.perf_counter()
    hands = DualHands.build(cfg.hand_points, device, cfg.seed)
    overall = tqdm(sources, desc="objects", unit="obj", disable=not progress)
    for src in overall:
        if _entry_path(out, src.code).is_file():
            continue
        try:
            obj, arrays, entry = _process_object(src, hands, cfg, device, progress)
        except BAD_INPUT as e:
            if not skip_bad:
                raise
            report.skipped.append({"code": src.code, "reason": str(e)})
            continue
        _write_object(out, obj, src.code, arrays, entry)
        overall.set_postfix(kept=entry["kept"])
    return finish_run(out, report, cfg, device, inputs, time.perf_counter() - start)


BAD_INPUT = (DatasetError, ValueError, OSError)


def _process_object(src: Source, hands: DualHands, cfg: SymOptConfig, device: str, progress: bool = False):
    """Load one source and run SymOpt on it -> (object, arrays, manifest entry); bad input raises BAD_INPUT.

    The one per-object step of both the local loop and the Ray tasks (:mod:`dhagrasp_warp.distributed`)."""
    obj, right_pose, scale = src.load()
    right_pose = check_poses(right_pose, f"object {src.code} ({src.origin})")
    scale = np.asarray(scale, dtype=np.float64)
    if len(right_pose) == 0:
        raise DatasetError(f"object {src.code} ({src.origin}): no grasps")
    t0 = time.perf_counter()
    with tqdm(total=pair_total(scale, cfg), desc=src.code, unit="pair", leave=False, disable=not progress) as bar:
        arrays, counts, plane = symopt_object(obj, right_pose, scale, hands, cfg, device, progress=bar.update)
    entry = {"code": src.code, "mesh": f"objects/{src.code}.obj", "source": src.origin,
             "category": getattr(obj, "category", None), **counts, "mirror_plane": plane.to_json(),
             "seconds": time.perf_counter() - t0}
    return obj, arrays, entry


def finish_run(out: Path, report: RunReport, cfg: SymOptConfig, device: str, inputs: dict | None,
               wall_time: float) -> RunReport:
    """Rebuild the manifest from the per-object entries on disk, fill ``report``'s totals, return it."""
    report.objects = [json.loads(p.read_text()) for p in sorted((out / "grasps").glob("*.json"))] \
        if (out / "grasps").is_dir() else []
    report.wall_time = wall_time
    keys = ("sources", "sources_dropped", "proposals", "discarded", "optimised", "kept")
    report.totals = {k: int(sum(o[k] for o in report.objects)) for k in keys}
    seconds = sum(o["seconds"] for o in report.objects)
    report.totals["proposals_per_s"] = report.totals["proposals"] / seconds if seconds > 0 else 0.0
    kept = report.totals["kept"]
    report.totals["mean_steps"] = sum(o["mean_steps"] * o["kept"] for o in report.objects) / kept if kept else 0.0
    write_manifest(out, {
        "kind": "dual-hand", "generator": "symopt", "inputs": inputs or {}, "config": cfg.to_json(),
        "versions": versions(), "device": device, "totals": report.totals, "wall_time": report.wall_time,
        "skipped": report.skipped, "objects": report.objects,
    })
    return report


def _write_object(out: Path, obj, code: str, arrays: dict, entry: dict) -> None:
    (out / "objects").mkdir(parents=True, exist_ok=True)
    write_object(obj, out / "objects" / f"{code}.obj")   # rewritten on a rerun: the JSON entry commits
    atomic_save_npz(out / "grasps" / f"{code}.npz", **arrays)
    atomic_write_text(_entry_path(out, code), json.dumps(entry, indent=2))


MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")


def find_mesh(mesh_root: str | Path, code: str) -> Path:
    """``<root>/<code>/`` (DexGraspNet meshdata) or ``<root>/<code>.<obj|stl|ply|off|glb>``."""
    root = Path(mesh_root)
    if (root / code).is_dir():
        return root / code
    for suffix in MESH_SUFFIXES:
        if (root / f"{code}{suffix}").is_file():
            return root / f"{code}{suffix}"
    raise DatasetError(f"object {code}: no mesh under {root} (looked for {code}/ and {code}.obj|stl|ply|off|glb)")


def demo_sources(codes: list[str] | None = None) -> list[Source]:
    """The built-in demo objects with their shipped seed grasps."""
    from ..demo import demo_objects
    from ..seed import load_demo_seeds

    seeds = load_demo_seeds()
    objs = {o.code: o for o in demo_objects()}
    return [Source(c, (lambda c=c: (objs[c], seeds[c]["right_pose"], seeds[c]["scale"])), "built-in demo set")
            for c in (codes or list(objs)) if _known(c, objs, "demo set")]


def dataset_sources(folder: str | Path, codes: list[str] | None = None) -> list[Source]:
    """Right-hand grasps of a dataset folder in the project's format."""
    from ..dataset import Dataset

    ds = Dataset(folder)

    def load(code):
        g = ds.grasps(code)
        return ds.load_object(code), g["right_pose"], g["scale"]

    return [Source(c, (lambda c=c: load(c)), str(folder)) for c in (codes or ds.codes) if _known(c, ds.objects, folder)]


def dexgraspnet_sources(grasp_dir: str | Path, mesh_root: str | Path, trust_pickle: bool, hand,
                        codes: list[str] | None = None) -> list[Source]:
    """A folder of DexGraspNet ``<code>.npy`` files and a mesh folder (meshdata layout or flat)."""
    from ..interop import read_dexgraspnet
    from ..objects import load_object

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

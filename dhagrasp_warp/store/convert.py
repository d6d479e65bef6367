"""Conversion between dataset folders and the anchors' .npy formats (``python -m dhagrasp_warp.dataset
export|import`` does its work here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..objects import load_object
from .bimangrasp import read_bimangrasp, write_bimangrasp
from .dexgraspnet import read_dexgraspnet, write_dexgraspnet
from .errors import DatasetError
from .meshes import find_mesh
from .reader import Dataset
from .writer import DatasetWriter, refuse_own_input

FORMATS = ("dexgraspnet", "bimangrasp")


def _hands():
    import torch

    from ..hand import ShadowHand

    return ShadowHand("right", dtype=torch.float64), ShadowHand("left", dtype=torch.float64)


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r} (dexgraspnet or bimangrasp)")


def export_dataset(folder: str | Path, out: str | Path, fmt: str, force: bool = False,
                   inside_ok: bool = False) -> list[Path]:
    """Write every object of a dataset folder as ``<out>/<code>.npy`` in DexGraspNet's (right hands)
    or BimanGrasp's (both hands) format. Returns the files written. An existing ``<code>.npy`` is
    replaced only with ``force``; ``out`` may lie inside ``folder`` only with ``inside_ok``."""
    _check_format(fmt)
    ds = Dataset(folder)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder; choose another --out")
    if not (inside_ok and Path(folder).resolve() in out.resolve().parents):
        refuse_own_input(out, [folder])
    existing = [c for c in ds.codes if (out / f"{c}.npy").exists()]
    if existing and not force:
        raise DatasetError(f"{out / (existing[0] + '.npy')}: exists ({len(existing)} of the files would be "
                           "replaced); pass --force to overwrite them, or choose another --out")
    grasps = {code: ds.grasps(code) for code in ds.codes}   # read and check everything before writing
    if fmt == "bimangrasp":
        for code, g in grasps.items():
            if "left_pose" not in g:
                raise DatasetError(f"{folder}: object {code} has no left hands; BimanGrasp's format is dual-hand")
    right, left = _hands()
    written = []
    for code, g in grasps.items():
        path = out / f"{code}.npy"
        if fmt == "dexgraspnet":
            write_dexgraspnet(path, right, g["right_pose"], g["scale"])
        else:
            write_bimangrasp(path, right, left, g["right_pose"], g["left_pose"], g["scale"])
        written.append(path)
    return written


def import_files(grasp_dir: str | Path, mesh_root: str | Path, out: str | Path, fmt: str, trust_pickle: bool,
                 force: bool = False) -> list[str]:
    """Read a folder of the anchors' ``<code>.npy`` files (+ meshes) into a dataset folder ``out``."""
    _check_format(fmt)
    grasp_dir = Path(grasp_dir)
    if not grasp_dir.is_dir():
        raise DatasetError(f"{grasp_dir}: grasp folder is missing")
    files = sorted(grasp_dir.glob("*.npy"))
    if not files:
        raise DatasetError(f"{grasp_dir}: no grasp files (*.npy) found")
    kind = "single-hand" if fmt == "dexgraspnet" else "dual-hand"
    writer = DatasetWriter(out, kind, f"import-{fmt}", inputs={"grasps": str(grasp_dir), "meshes": str(mesh_root)},
                           input_paths=[grasp_dir, mesh_root], force=force, count_key="grasps")
    right, left = _hands()
    objects = []
    for path in files:
        code = path.stem
        if fmt == "dexgraspnet":
            rp, scale = read_dexgraspnet(path, right, trust_pickle)
            arrays = {"right_pose": rp.astype(np.float32)}
        else:
            rp, lp, scale = read_bimangrasp(path, right, left, trust_pickle)
            arrays = {"right_pose": rp.astype(np.float32), "left_pose": lp.astype(np.float32)}
        obj = load_object(find_mesh(mesh_root, code))
        entry = {"code": code, "mesh": f"objects/{code}.obj", "source": str(path), "grasps": len(rp)}
        writer.write(code, obj, {"scale": scale.astype(np.float32), **arrays}, entry)
        objects.append(entry)
    writer.finish(objects=objects)
    return [o["code"] for o in objects]

"""The anchors' grasp files: DexGraspNet's and BimanGrasp's pickled .npy lists.

- DexGraspNet: ``<code>.npy``, a list of ``{'qpos': {22 joints, WRJTx..z, WRJRx..z}, 'scale': s}``
  (right hand; WRJT/WRJR = palm pose in the object frame, Euler static 'sxyz').
- BimanGrasp: a list of ``{'scale': s, 'qpos_right': {...}, 'qpos_left': {...}}``.

Both are pickles, which can run code when loaded: reading one needs ``trust_pickle=True``.

BimanGrasp's left hand is not a mirror image: it is the right hand's kinematic chain with the
thumb base moved to +y and every joint range negated, and it keeps the right hand's (unmirrored)
meshes. Our left hand is the exact mirror (M = diag(1, -1, 1)). Their palm frame coincides with
ours, and a mirrored hinge of axis a turns by theta where theirs turns by theta about a when a is
along y (J3 abduction, THJ1, THJ0) and by -theta when a lies in the x-z plane (all others), so
the conversion is exact for the kinematic frames. What cannot be represented: our THJ0 range
[-1.571, 0] maps outside BimanGrasp's [0, 1.571] (their thumb tip bends the other way), and their
visual meshes are not mirrored, so surfaces differ by the hand's small left-right asymmetries.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import torch

from .dataset import DatasetError

#: Joints whose value keeps its sign in BimanGrasp's left hand (hinge axis along the palm's y).
BIMANGRASP_SAME_SIGN = ("FFJ3", "MFJ3", "RFJ3", "LFJ3", "THJ1", "THJ0")


def read_npy_list(path: str | Path, trust_pickle: bool) -> list:
    """Load a pickled .npy list, only when the caller trusts the file."""
    path = Path(path)
    if not trust_pickle:
        raise DatasetError(f"{path}: anchors' .npy files are pickles, which run code when loaded; "
                           "pass --trust-pickle (trust_pickle=True) if you trust this file")
    if not path.is_file():
        raise DatasetError(f"{path}: file is missing")
    try:
        data = np.load(path, allow_pickle=True)
    except (ValueError, OSError, pickle.UnpicklingError, EOFError) as e:
        raise DatasetError(f"{path}: unreadable .npy ({e})") from e
    entries = list(data.tolist() if isinstance(data, np.ndarray) and data.dtype == object else data)
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "scale" not in e:
            raise DatasetError(f"{path}: entry {i} is not a dict with a 'scale'")
    return entries


def _poses(hand, dicts: list, path: Path, key: str) -> np.ndarray:
    for i, e in enumerate(dicts):
        if key not in e:
            raise DatasetError(f"{path}: entry {i} has no {key!r}")
    try:
        return hand.pose_from_qpos([e[key] for e in dicts]).cpu().numpy()
    except ValueError as err:
        raise DatasetError(f"{path}: {err}") from err


def read_dexgraspnet(path: str | Path, hand, trust_pickle: bool) -> tuple[np.ndarray, np.ndarray]:
    """A DexGraspNet ``<code>.npy`` -> (right_pose (N, 31), scale (N,))."""
    entries = read_npy_list(path, trust_pickle)
    return _poses(hand, entries, Path(path), "qpos"), np.array([float(e["scale"]) for e in entries])


def _to_bimangrasp_left(qpos: dict) -> dict:
    """Our left joint values <-> BimanGrasp's (an involution); wrist keys pass through."""
    out = {}
    for key, value in qpos.items():
        joint = key.split(":")[-1]
        negate = joint[:2] in ("FF", "MF", "RF", "LF", "TH") and joint not in BIMANGRASP_SAME_SIGN
        out[key] = -value if negate else value
    return out


def read_bimangrasp(path: str | Path, right, left, trust_pickle: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A BimanGrasp .npy -> (right_pose, left_pose (our mirrored-left convention), scale)."""
    path = Path(path)
    entries = read_npy_list(path, trust_pickle)
    rp = _poses(right, entries, path, "qpos_right")
    ours = [{"qpos_left": _to_bimangrasp_left(e["qpos_left"])} for e in entries]  # the map is an involution
    return rp, _poses(left, ours, path, "qpos_left"), np.array([float(e["scale"]) for e in entries])


def dexgraspnet_entries(hand, right_pose: np.ndarray, scale: np.ndarray) -> list[dict]:
    qpos = hand.qpos_from_pose(torch.as_tensor(right_pose, dtype=torch.float64))
    return [{"qpos": q, "scale": float(s)} for q, s in zip(qpos, scale)]


def bimangrasp_entries(right, left, right_pose: np.ndarray, left_pose: np.ndarray, scale: np.ndarray) -> list[dict]:
    qr = right.qpos_from_pose(torch.as_tensor(right_pose, dtype=torch.float64))
    ql = left.qpos_from_pose(torch.as_tensor(left_pose, dtype=torch.float64))
    return [{"scale": float(s), "qpos_right": a, "qpos_left": _to_bimangrasp_left(b)} for a, b, s in zip(qr, ql, scale)]


def write_npy_list(path: str | Path, entries: list) -> None:
    from .dataset import _atomic_write

    arr = np.empty(len(entries), dtype=object)
    arr[:] = entries
    _atomic_write(Path(path), lambda f: np.save(f, arr, allow_pickle=True))


def export_dataset(folder: str | Path, out: str | Path, fmt: str) -> list[Path]:
    """Write every object of a dataset folder as ``<out>/<code>.npy`` in DexGraspNet's (right hands)
    or BimanGrasp's (both hands) format. Returns the files written."""
    from .dataset import Dataset
    from .hand import ShadowHand

    ds = Dataset(folder)
    right, left = ShadowHand("right", dtype=torch.float64), ShadowHand("left", dtype=torch.float64)
    written = []
    for code in ds.codes:
        g = ds.grasps(code)
        if fmt == "dexgraspnet":
            entries = dexgraspnet_entries(right, g["right_pose"], g["scale"])
        elif fmt == "bimangrasp":
            if "left_pose" not in g:
                raise DatasetError(f"{folder}: object {code} has no left hands; BimanGrasp's format is dual-hand")
            entries = bimangrasp_entries(right, left, g["right_pose"], g["left_pose"], g["scale"])
        else:
            raise ValueError(f"unknown format {fmt!r} (dexgraspnet or bimangrasp)")
        path = Path(out) / f"{code}.npy"
        write_npy_list(path, entries)
        written.append(path)
    return written


def import_files(grasp_dir: str | Path, mesh_root: str | Path, out: str | Path, fmt: str, trust_pickle: bool) -> list[str]:
    """Read a folder of the anchors' ``<code>.npy`` files (+ meshes) into a dataset folder ``out``."""
    from .dataset import atomic_save_npz, write_manifest
    from .hand import ShadowHand
    from .objects import load_object, write_object
    from .symopt.run import find_mesh

    files = sorted(Path(grasp_dir).glob("*.npy"))
    if not files:
        raise DatasetError(f"{grasp_dir}: no grasp files (*.npy) found")
    right, left = ShadowHand("right", dtype=torch.float64), ShadowHand("left", dtype=torch.float64)
    out = Path(out)
    (out / "objects").mkdir(parents=True, exist_ok=True)
    objects = []
    for path in files:
        code = path.stem
        if fmt == "dexgraspnet":
            rp, scale = read_dexgraspnet(path, right, trust_pickle)
            arrays = {"right_pose": rp.astype(np.float32)}
        elif fmt == "bimangrasp":
            rp, lp, scale = read_bimangrasp(path, right, left, trust_pickle)
            arrays = {"right_pose": rp.astype(np.float32), "left_pose": lp.astype(np.float32)}
        else:
            raise ValueError(f"unknown format {fmt!r} (dexgraspnet or bimangrasp)")
        write_object(load_object(find_mesh(mesh_root, code)), out / "objects" / f"{code}.obj")
        atomic_save_npz(out / "grasps" / f"{code}.npz", scale=scale.astype(np.float32), **arrays)
        objects.append({"code": code, "mesh": f"objects/{code}.obj", "source": str(path), "grasps": len(rp)})
    kind = "single-hand" if fmt == "dexgraspnet" else "dual-hand"
    write_manifest(out, {"kind": kind, "generator": f"import-{fmt}", "inputs": {"grasps": str(grasp_dir),
                                                                              "meshes": str(mesh_root)},
                         "objects": objects})
    return [o["code"] for o in objects]

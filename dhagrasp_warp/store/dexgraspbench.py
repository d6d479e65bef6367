"""DexGraspBench's per-grasp layout: one pickled dict per grasp, pregrasp / grasp / squeeze targets.

DexGraspBench (the MuJoCo grasp benchmark of BODex, ICRA 2025) replays each grasp from one
``<i>.npy`` file, a dict saved with ``np.save`` holding the object (``obj_path``, ``obj_scale``,
``obj_pose`` = position + quaternion w x y z) and the hand's ``pregrasp_qpos``, ``grasp_qpos`` and
``squeeze_qpos``. For a floating (mocap) hand a qpos is ``[position (3), quaternion w x y z (4),
joints]``. Layout written here::

    OUT/objects/<code>.obj                 the dataset's normalised mesh (physical = mesh * obj_scale)
    OUT/graspdata/<code>/<i>.npy           grasp i of object <code>

Keys per file: ``obj_path`` (relative to OUT), ``obj_scale``, ``obj_pose`` (identity: the palm poses
are in the object frame), ``pregrasp_qpos`` / ``grasp_qpos`` / ``squeeze_qpos`` (29,) of the right
hand and ``left_pregrasp_qpos`` / ``left_grasp_qpos`` / ``left_squeeze_qpos`` of the left hand
(the project's mirrored left hand; dual-hand datasets only), ``joint_names`` (the 22 joints in
DexGraspNet order, the order of the qpos tail: DexGraspBench's Shadow MJCF orders the thumb last,
so a consumer maps joints by name), ``hand_name`` ("shadow"), ``squeeze_source`` and ``code``,
``grasp_index``.

Squeeze: the dataset's stored ``right_squeeze`` / ``left_squeeze`` poses when it has them
(``squeeze_source = "stored"``); otherwise the grasp pose itself (``"grasp"``: the dataset has no
squeeze pose, and the exporter says so). Pregrasp: DexGraspBench derives the squeeze from the
pregrasp as ``squeeze = 2 grasp - pregrasp`` (its BODex conversion), i.e. the fingers open by as much
before the grasp as they close after it; here ``pregrasp = 2 grasp - squeeze`` for a stored squeeze,
and, without one, the grasp with every joint moved ``OPEN_FRACTION`` of the way to the open hand (all
joints 0, the flat hand, clamped to the limits). The palm pose of the pregrasp is the grasp's.

The files are pickles: reading them needs ``trust_pickle=True`` (``--trust-pickle``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .atomic import atomic_save_npz, atomic_write_text
from .errors import DatasetError
from ..pose import JOINTS, ROT6D, TRANSLATION
from .reader import Dataset
from .writer import write_manifest

OPEN_FRACTION = 0.5
QPOS_DIM = 3 + 4 + 22


def pose_to_qpos(pose: np.ndarray) -> np.ndarray:
    """(N, 31) ``[t, rot6d, joints]`` -> (N, 29) ``[t, quaternion w x y z, joints]`` (float64)."""
    import torch

    from ..rotation import matrix_to_quat, rot6d_to_matrix

    p = torch.as_tensor(np.asarray(pose, np.float64))
    q = matrix_to_quat(rot6d_to_matrix(p[:, ROT6D]))
    return torch.cat([p[:, TRANSLATION], q, p[:, JOINTS]], dim=1).numpy()


def qpos_to_pose(qpos: np.ndarray) -> np.ndarray:
    """(N, 29) ``[t, quaternion w x y z, joints]`` -> (N, 31) ``[t, rot6d, joints]`` (float64)."""
    import torch

    from ..rotation import matrix_to_rot6d, quat_to_matrix

    q = torch.as_tensor(np.asarray(qpos, np.float64))
    return torch.cat([q[:, :3], matrix_to_rot6d(quat_to_matrix(q[:, 3:7])), q[:, 7:]], dim=1).numpy()


def pregrasp_joints(grasp: np.ndarray, squeeze: np.ndarray | None, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Joint angles (N, 22) of the pregrasp (see the module docstring), clamped to [lower, upper]."""
    if squeeze is not None:
        pre = 2.0 * grasp - squeeze
    else:
        open_hand = np.clip(np.zeros_like(grasp), lower, upper)
        pre = grasp + OPEN_FRACTION * (open_hand - grasp)
    return np.clip(pre, lower, upper)


def export_dexgraspbench(folder: str | Path, out: str | Path, progress=None) -> dict:
    """Write every grasp of the dataset ``folder`` in DexGraspBench's layout under ``out``.
    Returns ``{"files": n, "squeeze": {code: "stored" | "grasp"}}``."""
    from ..hand import JOINT_NAMES, ShadowHand
    from ..objects import write_object

    ds, out = Dataset(folder), Path(out)
    limits = {}
    for side in ("right", "left"):
        h = ShadowHand(side, n_surface_points=16)
        limits[side] = (h.joint_lower.double().numpy(), h.joint_upper.double().numpy())
    report = {"files": 0, "squeeze": {}}
    for code in ds.codes:
        g = ds.grasps(code)
        write_object(ds.load_object(code), out / "objects" / f"{code}.obj")
        sides = [s for s in ("right", "left") if f"{s}_pose" in g]
        stored = all(f"{s}_squeeze" in g for s in sides)
        report["squeeze"][code] = "stored" if stored else "grasp"
        per_side = {}
        for side in sides:
            grasp = pose_to_qpos(g[f"{side}_pose"])
            squeeze = pose_to_qpos(g[f"{side}_squeeze"]) if stored else grasp.copy()
            pre = grasp.copy()
            pre[:, 7:] = pregrasp_joints(grasp[:, 7:], squeeze[:, 7:] if stored else None, *limits[side])
            per_side[side] = (pre, grasp, squeeze)
        for i in range(len(g["right_pose"])):
            entry = {"obj_path": f"objects/{code}.obj", "obj_scale": float(g["scale"][i]),
                     "obj_pose": np.array([0.0, 0, 0, 1, 0, 0, 0]), "hand_name": "shadow",
                     "joint_names": list(JOINT_NAMES), "squeeze_source": report["squeeze"][code],
                     "code": code, "grasp_index": i}
            for side, (pre, grasp, squeeze) in per_side.items():
                prefix = "" if side == "right" else "left_"
                entry[f"{prefix}pregrasp_qpos"] = pre[i]
                entry[f"{prefix}grasp_qpos"] = grasp[i]
                entry[f"{prefix}squeeze_qpos"] = squeeze[i]
            _save_pickle(out / "graspdata" / code / f"{i}.npy", entry)
            report["files"] += 1
        if progress is not None:
            progress(code)
    atomic_write_text(out / "dhagrasp_manifest.json", json.dumps(ds.manifest, indent=2))
    return report


def _save_pickle(path: Path, entry: dict) -> None:
    """``np.save`` of the dict (what DexGraspBench loads with ``.item()``), atomically: a temporary
    file in the same folder, then a rename."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, entry, allow_pickle=True)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_grasp_file(path: str | Path, trust_pickle: bool) -> dict:
    """One DexGraspBench grasp file -> its dict (qpos arrays checked), only when trusted."""
    path = Path(path)
    if not trust_pickle:
        raise DatasetError(f"{path}: DexGraspBench files are pickles, which run code when loaded; pass "
                           "--trust-pickle (trust_pickle=True) if you trust this file")
    try:
        entry = np.load(path, allow_pickle=True).item()
    except (ValueError, OSError, EOFError, AttributeError) as e:
        raise DatasetError(f"{path}: unreadable DexGraspBench grasp ({e})") from e
    if not isinstance(entry, dict):
        raise DatasetError(f"{path}: not a dict")
    for key in ("obj_path", "obj_scale", "grasp_qpos"):
        if key not in entry:
            raise DatasetError(f"{path}: missing key {key!r}")
    for key, value in entry.items():
        if key.endswith("_qpos"):
            a = np.asarray(value, np.float64)
            if a.shape != (QPOS_DIM,) or not np.isfinite(a).all():
                raise DatasetError(f"{path}: {key} must be {QPOS_DIM} finite values, got shape {a.shape}")
    return entry


def import_dexgraspbench(src: str | Path, out: str | Path, trust_pickle: bool) -> list[str]:
    """Read ``src`` (the layout above) back into a dataset folder ``out``: ``right_pose``,
    ``left_pose`` (when present), ``right_squeeze`` / ``left_squeeze`` (when stored), ``scale``."""
    from ..objects import load_object, write_object

    src, out = Path(src), Path(out)
    folders = sorted(p for p in (src / "graspdata").glob("*") if p.is_dir())
    if not folders:
        raise DatasetError(f"{src}: no graspdata/<code>/ folders (not a DexGraspBench export)")
    manifest_path = src / "dhagrasp_manifest.json"
    base = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    entries = []
    for folder in folders:
        code = folder.name
        files = sorted(folder.glob("*.npy"), key=lambda p: (not p.stem.isdigit(), int(p.stem) if p.stem.isdigit() else 0, p.stem))
        if not files:
            raise DatasetError(f"{folder}: no grasp files")
        grasps = [read_grasp_file(f, trust_pickle) for f in files]
        arrays = {"scale": np.array([float(np.mean(e["obj_scale"])) for e in grasps], np.float32)}
        for side, prefix in (("right", ""), ("left", "left_")):
            if f"{prefix}grasp_qpos" not in grasps[0]:
                continue
            arrays[f"{side}_pose"] = qpos_to_pose(np.stack([e[f"{prefix}grasp_qpos"] for e in grasps])).astype(np.float32)
            if grasps[0].get("squeeze_source") == "stored":
                arrays[f"{side}_squeeze"] = qpos_to_pose(
                    np.stack([e[f"{prefix}squeeze_qpos"] for e in grasps])).astype(np.float32)
        mesh = src / grasps[0]["obj_path"]
        write_object(load_object(mesh), out / "objects" / f"{code}.obj")
        atomic_save_npz(out / "grasps" / f"{code}.npz", **arrays)
        entries.append({"code": code, "mesh": f"objects/{code}.obj", "grasps": len(grasps)})
    kind = "dual-hand" if "left_pose" in arrays else "single-hand"
    manifest = {k: v for k, v in base.items() if k not in ("format", "version", "objects")}
    write_manifest(out, {**manifest, "kind": manifest.get("kind", kind),
                         "imported_from": {"format": "dexgraspbench", "path": str(src)}, "objects": entries})
    return [e["code"] for e in entries]


def export_command(folder, out) -> str:
    """``dataset export --format dexgraspbench``: export and say where squeeze poses came from."""
    report = export_dexgraspbench(folder, out)
    lines = [f"wrote {report['files']} DexGraspBench grasp files to {out}/graspdata/"]
    missing = [code for code, source in report["squeeze"].items() if source == "grasp"]
    if missing:
        lines.append(f"note: {len(missing)} object(s) have no squeeze pose (right_squeeze/left_squeeze): "
                     f"squeeze_qpos is the grasp pose ({', '.join(missing[:5])}{', ...' if len(missing) > 5 else ''})")
    return "\n".join(lines)


def import_command(src, out, trust_pickle: bool) -> str:
    codes = import_dexgraspbench(src, out, trust_pickle)
    return f"imported {len(codes)} objects into {out}"

"""Scenes from a dataset folder (``dhagrasp_warp.dataset``): grasps, SymOpt trajectories, and
validation motion, with every index and file checked before anything is written.

Files read besides the dataset's own (``manifest.json``, ``objects/<code>.obj``,
``grasps/<code>.npz``):

- ``trajectories/<code>.npz`` (SymOpt, optional): ``right_pose`` (T, K, 31), ``left_pose``
  (T, K, 31), ``pair_index`` (K,), the grasp (row of ``grasps/<code>.npz``) each column
  became; optional ``scale`` (K,), else the grasps' scales.
- a motion file (any path, from a validation run): ``object_positions`` (T, 3) and
  ``object_quats`` (T, 4, w x y z), the object body frame in the grasp frame at each step;
  optional ``gravity`` (3,) m/s^2 and ``fps``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dhagrasp_warp.dataset import Dataset, DatasetError, check_poses, read_npz
from dhagrasp_warp.store.layout import grasps_path, trajectory_path

from .export import export_grasps, write_trajectory, write_validation


def parse_selection(text: str):
    """``"3"`` -> 3, ``"0:16"`` / ``":8"`` / ``"2:"`` -> slice, ``"1,4,9"`` -> [1, 4, 9]."""
    try:
        if ":" in text:
            parts = [int(p) if p.strip() else None for p in text.split(":")]
            if len(parts) > 3:
                raise ValueError
            return slice(*parts)
        if "," in text:
            return [int(p) for p in text.split(",")]
        return int(text)
    except ValueError:
        raise ValueError(f"bad grasp selection {text!r}: use an index (3), a range (0:16) "
                         f"or a list (1,4,9)") from None


def select(spec, n: int, what: str) -> np.ndarray:
    """Indices chosen by ``spec`` (int, slice or sequence) among ``n``; an index outside
    [0, n) (a slice's stop included) raises DatasetError naming ``what``."""
    if isinstance(spec, slice):
        start, stop, step = spec.start or 0, n if spec.stop is None else spec.stop, spec.step or 1
        if not (0 <= start < stop <= n) or step < 1:
            raise DatasetError(f"{what}: grasp range {start}:{stop}:{step} outside the {n} grasps")
        return np.arange(start, stop, step)
    idx = np.atleast_1d(np.asarray(spec))
    if idx.dtype.kind not in "iu" or idx.ndim != 1 or not len(idx):
        raise DatasetError(f"{what}: grasp indices must be integers, got {spec!r}")
    bad = idx[(idx < 0) | (idx >= n)]
    if len(bad):
        raise DatasetError(f"{what}: grasp index {int(bad[0])} outside the {n} grasps")
    return idx


def load_trajectory(path) -> dict:
    """A SymOpt trajectory file, shapes checked (see the module docstring)."""
    path = Path(path)
    t = read_npz(path, ("right_pose", "left_pose", "pair_index"))
    for side in ("right_pose", "left_pose"):
        if t[side].ndim != 3:
            raise DatasetError(f"{path}: {side} must be (T, K, 31), got {t[side].shape}")
        check_poses(t[side].reshape(-1, t[side].shape[-1]), f"{path} {side}")
    if t["left_pose"].shape != t["right_pose"].shape:
        raise DatasetError(f"{path}: left_pose {t['left_pose'].shape} and right_pose "
                           f"{t['right_pose'].shape} differ")
    if t["pair_index"].shape != (t["right_pose"].shape[1],) or t["pair_index"].dtype.kind not in "iu":
        raise DatasetError(f"{path}: pair_index must be K = {t['right_pose'].shape[1]} integers")
    return t


def export_dataset(folder, out, code: str, grasps=0, trajectory: bool = False, motion=None,
                   contact_key: str | None = None, options=None, spacing: float | None = None,
                   fps: float | None = None) -> str:
    """Export object ``code`` of the dataset at ``folder`` to ``out``:

    - by default the grasps chosen by ``grasps`` (int, slice, list) on a grid, both hands when
      the file has ``left_pose``; ``contact_key`` names an array of the grasp file holding
      per-vertex contact maps (N, V) or (N, 2, V);
    - ``trajectory=True``: the SymOpt trajectories of those grasps (``trajectories/<code>.npz``);
    - ``motion``: a motion file of one validation trial of the (single) chosen grasp.
    Returns the path written."""
    ds = Dataset(folder)
    obj = ds.load_object(code)
    data = ds.grasps(code)
    grasp_file = grasps_path(ds.folder, code)
    n = len(data["right_pose"])
    idx = select(grasps, n, str(grasp_file))
    if trajectory and motion is not None:
        raise ValueError("choose a trajectory or a motion file, not both")
    if trajectory:
        path = trajectory_path(ds.folder, code)
        t = load_trajectory(path)
        column = {int(g): k for k, g in enumerate(t["pair_index"])}
        missing = [int(g) for g in idx if int(g) not in column]
        if missing:
            raise DatasetError(f"{path}: no trajectory for grasp {missing[0]} "
                               f"(it has grasps {sorted(column)[:20]})")
        select(t["pair_index"], n, f"{path} pair_index")
        scale = t["scale"] if "scale" in t else data["scale"][t["pair_index"]]
        return write_trajectory(out, obj, t["right_pose"], t["left_pose"], scale, t["pair_index"],
                                [column[int(g)] for g in idx], fps=fps or 30.0, options=options,
                                spacing=spacing)
    left = data.get("left_pose")
    if motion is not None:
        if len(idx) != 1:
            raise ValueError(f"a motion file replays one grasp; {len(idx)} were chosen")
        m = read_npz(Path(motion), ("object_positions", "object_quats"))
        g = int(idx[0])
        return write_validation(out, obj, data["right_pose"][g], None if left is None else left[g],
                                m["object_positions"], m["object_quats"], data["scale"][g],
                                fps=fps or float(m.get("fps", 60.0)), gravity=m.get("gravity"),
                                options=options, name=f"grasp_{g:04d}")
    contact = None
    if contact_key is not None:
        if contact_key not in data:
            raise DatasetError(f"{grasp_file}: no array {contact_key!r} (has {sorted(data)})")
        contact = data[contact_key][idx]
    return export_grasps(out, obj, data["right_pose"][idx], None if left is None else left[idx],
                         data["scale"][idx], contact, options, spacing, indices=idx)

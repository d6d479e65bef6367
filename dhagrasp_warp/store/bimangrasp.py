"""BimanGrasp's grasp files: a pickled list of ``{'scale': s, 'qpos_right': {...}, 'qpos_left': {...}}``.
Reading needs ``trust_pickle=True``.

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

from pathlib import Path

import numpy as np

from .errors import DatasetError
from .npy import poses, read_npy_list, scales, write_npy_list

#: Joints whose value keeps its sign in BimanGrasp's left hand (hinge axis along the palm's y).
BIMANGRASP_SAME_SIGN = ("FFJ3", "MFJ3", "RFJ3", "LFJ3", "THJ1", "THJ0")


def to_bimangrasp_left(qpos: dict) -> dict:
    """Our left joint values <-> BimanGrasp's (an involution); wrist keys pass through."""
    out = {}
    for key, value in qpos.items():
        joint = key.split(":")[-1]
        negate = joint[:2] in ("FF", "MF", "RF", "LF", "TH") and joint not in BIMANGRASP_SAME_SIGN
        out[key] = -value if negate else value
    return out


def read_bimangrasp(path: str | Path, right, left, trust_pickle: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A BimanGrasp .npy -> (right_pose, left_pose (our mirrored-left convention), scale)."""
    entries = read_npy_list(path, trust_pickle)
    rp = poses(right, entries, path, "qpos_right")
    for i, e in enumerate(entries):
        if not isinstance(e.get("qpos_left"), dict):
            raise DatasetError(f"{path}: entry {i} has no 'qpos_left' dict")
    ours = [{"qpos_left": to_bimangrasp_left(e["qpos_left"])} for e in entries]  # the map is an involution
    return rp, poses(left, ours, path, "qpos_left"), scales(entries, path)


def bimangrasp_entries(right, left, right_pose: np.ndarray, left_pose: np.ndarray, scale: np.ndarray) -> list[dict]:
    """BimanGrasp's entries of our dual-hand poses (N, 31) each and scales (N,)."""
    import torch

    qr = right.qpos_from_pose(torch.as_tensor(right_pose, dtype=torch.float64))
    ql = left.qpos_from_pose(torch.as_tensor(left_pose, dtype=torch.float64))
    return [{"scale": float(s), "qpos_right": a, "qpos_left": to_bimangrasp_left(b)} for a, b, s in zip(qr, ql, scale)]


def write_bimangrasp(path: str | Path, right, left, right_pose, left_pose, scale) -> Path:
    """Write dual-hand poses and scales as a BimanGrasp .npy, atomically."""
    return write_npy_list(path, bimangrasp_entries(right, left, right_pose, left_pose, scale))

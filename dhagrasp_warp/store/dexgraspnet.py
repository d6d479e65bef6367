"""DexGraspNet's grasp files: ``<code>.npy``, a pickled list of ``{'qpos': {22 joints, WRJTx..z,
WRJRx..z}, 'scale': s}`` (right hand; WRJT/WRJR = palm pose in the object frame, Euler static
'sxyz'). Reading needs ``trust_pickle=True``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .npy import poses, read_npy_list, scales, write_npy_list


def read_dexgraspnet(path: str | Path, hand, trust_pickle: bool) -> tuple[np.ndarray, np.ndarray]:
    """A DexGraspNet ``<code>.npy`` -> (right_pose (N, 31), scale (N,))."""
    entries = read_npy_list(path, trust_pickle)
    return poses(hand, entries, path, "qpos"), scales(entries, path)


def dexgraspnet_entries(hand, right_pose: np.ndarray, scale: np.ndarray) -> list[dict]:
    """DexGraspNet's entries of right-hand poses (N, 31) and scales (N,)."""
    import torch

    qpos = hand.qpos_from_pose(torch.as_tensor(right_pose, dtype=torch.float64))
    return [{"qpos": q, "scale": float(s)} for q, s in zip(qpos, scale)]


def write_dexgraspnet(path: str | Path, hand, right_pose: np.ndarray, scale: np.ndarray) -> Path:
    """Write right-hand poses and scales as a DexGraspNet ``<code>.npy``, atomically."""
    return write_npy_list(path, dexgraspnet_entries(hand, right_pose, scale))

"""The hand pose layout, named once: ``pose (..., 31) = [t (3), rot6d (6), joints (22)]``.

- ``t``: the palm frame's origin in the object frame (metres);
- ``rot6d``: the first two COLUMNS of the palm rotation R (:func:`dhagrasp_warp.rotation.rot6d_to_matrix`);
- ``joints``: the 22 finger joint angles (rad) in DexGraspNet's order (``dhagrasp_warp.hand.JOINT_NAMES``).

A dual-hand pair (SymOpt's optimisation variable) is ``[right pose (31), left pose (31)]``, (..., 62).

Slices work on numpy arrays and torch tensors alike; :func:`split` / :func:`join` take either.
Plain Python and numpy: importing this module loads no torch.
"""

from __future__ import annotations

import numpy as np

__all__ = ["N_JOINTS", "POSE_DIM", "TRANSLATION", "ROT6D", "PALM", "JOINTS", "PAIR_DIM", "RIGHT", "LEFT",
           "RIGHT_JOINTS", "LEFT_JOINTS", "split", "join"]

N_JOINTS = 22
"""Finger joints of the ShadowHand (wrist excluded)."""
POSE_DIM = 3 + 6 + N_JOINTS  # 31
TRANSLATION = slice(0, 3)
ROT6D = slice(3, 9)
PALM = slice(0, 9)
"""The palm frame: translation and rot6d."""
JOINTS = slice(9, POSE_DIM)

PAIR_DIM = 2 * POSE_DIM
"""A right-left pair of poses side by side: ``[right (31), left (31)]``."""
RIGHT = slice(0, POSE_DIM)
LEFT = slice(POSE_DIM, PAIR_DIM)
RIGHT_JOINTS = slice(JOINTS.start, JOINTS.stop)
LEFT_JOINTS = slice(POSE_DIM + JOINTS.start, POSE_DIM + JOINTS.stop)


def split(pose):
    """pose (..., 31), numpy or torch -> views ``(t (..., 3), rot6d (..., 6), joints (..., 22))``."""
    if pose.shape[-1] != POSE_DIM:
        raise ValueError(f"a pose is (..., {POSE_DIM}), got {tuple(pose.shape)}")
    return pose[..., TRANSLATION], pose[..., ROT6D], pose[..., JOINTS]


def join(t, rot6d, joints):
    """``(t (..., 3), rot6d (..., 6), joints (..., 22))`` -> pose (..., 31), numpy or torch as given."""
    if t.shape[-1] != 3 or rot6d.shape[-1] != 6 or joints.shape[-1] != N_JOINTS:
        raise ValueError(f"join expects (..., 3), (..., 6), (..., {N_JOINTS}), got {tuple(t.shape)}, "
                         f"{tuple(rot6d.shape)}, {tuple(joints.shape)}")
    if isinstance(t, np.ndarray):
        return np.concatenate((t, rot6d, joints), axis=-1)
    import torch

    return torch.cat((t, rot6d, joints), dim=-1)

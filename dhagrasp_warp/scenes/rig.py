"""The ShadowHand as a USD articulation needs it: every body of the kinematic tree (the palm, 20
links with meshes and the two mesh-less thumb bodies ``thbase`` and ``thhub``), its rest frame,
its hinge, its meshes, collision primitives and mass properties, for either side.

Everything is numpy float64. The tree comes from the same MJCF the hand model reads
(``dhagrasp_warp.hand``); meshes and collision primitives from :class:`ShadowHand` (already
mirrored for the left hand); masses, centres of mass and inertias from MuJoCo's compiled model
of that MJCF (``<inertial>`` elements).

The left hand is the right hand conjugated by Mh = diag(1, -1, 1, 1) (hand.py): a body's rest
frame becomes Mh T Mh, a hinge anchor M p, and a hinge axis a becomes -M a (reflecting a rotation
flips its sense: M Rot(a, q) M = Rot(-M a, q)), so the same joint angles give the mirrored hand
with proper rigid transforms throughout. Posed bodies (:func:`body_transforms`) come from the
hand's own forward kinematics, :meth:`dhagrasp_warp.hand.ShadowHand.body_frames`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from dhagrasp_warp.hand import MIRROR_M

M3 = MIRROR_M  # the left hand's reflection, defined once (dhagrasp_warp.hand)
M4 = np.diag(np.append(MIRROR_M.diagonal(), 1.0))
_PREFIX = "robot0:"


@dataclass
class HandRig:
    """One side's articulation; arrays are indexed by body (parents before children)."""

    side: str
    names: list  # short body names ("palm", "ffknuckle", ...)
    parent: np.ndarray  # (B,) parent body, -1 for the palm
    rest: np.ndarray  # (B, 4, 4) body frame in its parent's frame at zero joint angles
    joint_names: list  # (B,) short joint name ("FFJ3") or None for the palm
    joint_index: np.ndarray  # (B,) column of the joint in pose[JOINTS], -1 for the palm
    joint_axis: np.ndarray  # (B, 3) unit hinge axis in the body frame
    joint_pos: np.ndarray  # (B, 3) hinge anchor in the body frame
    joint_ref: np.ndarray  # (B,) MJCF reference angle (rad)
    lower: np.ndarray  # (22,) joint limits (rad), pose order
    upper: np.ndarray
    meshes: list  # (B,) (verts (V, 3), faces (F, 3)) in the body frame, or None
    colliders: list  # (B,) list of {"name", "type": capsule|box, "pos", "quat" wxyz, "size"}
    mass: np.ndarray  # (B,) kg
    com: np.ndarray  # (B, 3) centre of mass in the body frame
    inertia: np.ndarray  # (B, 3) principal moments (kg m^2)
    principal: np.ndarray  # (B, 4) wxyz rotation of the principal axes in the body frame


def _short(name: str) -> str:
    return name[len(_PREFIX):] if name.startswith(_PREFIX) else name


def _transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _mass_properties(xml: str, names: list):
    """(mass, com, inertia, principal quat wxyz) per body from MuJoCo's compiled model."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(xml)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names]
    if min(ids) < 0:
        raise ValueError(f"{xml}: bodies {[n for n, i in zip(names, ids) if i < 0]} not found by MuJoCo")
    return (model.body_mass[ids].copy(), model.body_ipos[ids].copy(), model.body_inertia[ids].copy(),
            model.body_iquat[ids].copy())


@functools.lru_cache(maxsize=2)
def _fk_hand(side: str):
    """The float64 ShadowHand of ``side`` whose kinematics the rig exports (cached per side)."""
    import torch

    from dhagrasp_warp.hand import ShadowHand

    return ShadowHand(side, n_surface_points=1, dtype=torch.float64)


@functools.lru_cache(maxsize=2)
def hand_rig(side: str = "right") -> HandRig:
    """The articulation of ``ShadowHand(side)`` (cached per side)."""
    from dhagrasp_warp.hand import JOINT_NAMES, kinematic_tree, robot0_xml
    from dhagrasp_warp.rotation import mat_to_quat, quat_to_mat

    hand = _fk_hand(side)
    xml = robot0_xml()
    bodies = kinematic_tree().bodies
    full_names = [b.name for b in bodies]
    link = {n: i for i, n in enumerate(hand.link_names)}
    column = {n: i for i, n in enumerate(JOINT_NAMES)}
    mirror = side == "left"

    rest, jname, jindex, axis, jpos, ref = [], [], [], [], [], []
    for b in bodies:
        T = _transform(quat_to_mat(b.quat), b.pos)
        if len(b.joints) > 1:
            raise ValueError(f"{xml}: body {b.name} has {len(b.joints)} joints, expected at most one")
        j = b.joints[0] if b.joints else None
        if (j is None) != (b.parent < 0):
            raise ValueError(f"{xml}: body {b.name} must have exactly one hinge (none for the palm)")
        if j is not None and (j.type != "hinge" or j.name not in column):
            raise ValueError(f"{xml}: joint {j.name} of {b.name} is not one of the 22 hand hinges")
        a = j.axis if j is not None else np.array([1.0, 0.0, 0.0])
        p = j.pos if j is not None else np.zeros(3)
        rest.append(M4 @ T @ M4 if mirror else T)
        axis.append(-M3 @ a if mirror else a)
        jpos.append(M3 @ p if mirror else p)
        jname.append(_short(j.name) if j is not None else None)
        jindex.append(column[j.name] if j is not None else -1)
        ref.append(j.ref if j is not None else 0.0)

    mass, com, inertia, iquat = _mass_properties(xml, full_names)
    if mirror:
        com = com @ M3
        iquat = np.stack([mat_to_quat(M3 @ quat_to_mat(q) @ M3) for q in iquat])
    return HandRig(
        side=side,
        names=[_short(n) for n in full_names],
        parent=np.array([b.parent for b in bodies]),
        rest=np.stack(rest),
        joint_names=jname,
        joint_index=np.array(jindex),
        joint_axis=np.stack(axis),
        joint_pos=np.stack(jpos),
        joint_ref=np.array(ref),
        lower=hand.joint_lower.numpy().copy(),
        upper=hand.joint_upper.numpy().copy(),
        meshes=[hand.link_meshes[link[n]] if n in link else None for n in full_names],
        colliders=[hand.collision_geoms[link[n]] if n in link else [] for n in full_names],
        mass=mass, com=com, inertia=inertia, principal=iquat,
    )


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: unit ``axis`` (3,), angles (T,) -> (T, 3, 3)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def body_transforms(rig: HandRig, pose: np.ndarray) -> np.ndarray:
    """(T, 31) poses -> (T, B, 4, 4) world (object-frame) transform of every body: the hand's own
    forward kinematics (:meth:`dhagrasp_warp.hand.ShadowHand.body_frames`, torch float64), bodies in
    ``rig.names`` order (both follow ``kinematic_tree().bodies``)."""
    import torch

    R, t = _fk_hand(rig.side).body_frames(torch.from_numpy(np.ascontiguousarray(pose, np.float64)))
    out = np.tile(np.eye(4), (*R.shape[:-2], 1, 1))
    out[..., :3, :3] = R.numpy()
    out[..., :3, 3] = t.numpy()
    return out


def joint_frames(rig: HandRig, k: int):
    """Hinge ``k`` as USD wants it: (axis token, localPos0, localRot0, localPos1, localRot1),
    rotations as 3x3 matrices, such that parent localPose0 RotAxis(q) == child localPose1.
    The joint frame's axis is the hinge axis: identity when the axis is +X, +Y or +Z, else the
    shortest rotation taking X to it (token "X")."""
    a = rig.joint_axis[k]
    for token, e in zip("XYZ", np.eye(3)):
        if np.allclose(a, e, atol=1e-12):
            Q = np.eye(3)
            break
    else:
        token, Q = "X", _rotation_between(np.array([1.0, 0.0, 0.0]), a)
    rest = rig.rest[k]
    ref = axis_rotation(a, np.array([-rig.joint_ref[k]]))[0]
    p = rig.joint_pos[k]
    return token, rest[:3, 3] + rest[:3, :3] @ p, rest[:3, :3] @ ref @ Q, p.copy(), Q


def _rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The shortest rotation taking unit u to unit v (a half turn about an orthogonal axis if
    they are opposite)."""
    w = np.cross(u, v)
    s, c = np.linalg.norm(w), float(u @ v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        w = np.cross(u, np.eye(3)[np.argmin(np.abs(u))])
        return axis_rotation(w / np.linalg.norm(w), np.array([np.pi]))[0]
    return axis_rotation(w / s, np.array([np.arctan2(s, c)]))[0]

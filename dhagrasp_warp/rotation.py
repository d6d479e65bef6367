"""Rotation helpers (torch, batched over leading dimensions, differentiable).

Conventions
-----------
- 6D rotation (Zhou et al. 2019, "On the Continuity of Rotation Representations in Neural
  Networks"): the 6D vector is the first two COLUMNS of R, ``[R[:, 0], R[:, 1]]``.
  ``rot6d_to_matrix`` recovers R by Gram-Schmidt on those two columns.
- Euler 'sxyz' (static / extrinsic x, then y, then z), as in transforms3d's ``axes='sxyz'``
  and DexGraspNet's WRJRx/WRJRy/WRJRz: ``R = Rz(c) @ Ry(b) @ Rx(a)`` for angles ``(a, b, c)``.
- Quaternions are ``(w, x, y, z)`` (scalar first, as MuJoCo and MJCF write them) everywhere in the
  project: the torch ``quat_to_matrix`` / ``matrix_to_quat`` and the numpy ``quat_to_mat`` /
  ``mat_to_quat`` / ``quat_mul`` (single quaternions, for model files). Libraries that demand
  ``(x, y, z, w)`` (Warp transforms, scipy's ``Rotation``) are met at the boundary only, through
  ``wxyz_to_xyzw`` / ``xyzw_to_wxyz`` and ``matrix_to_quat_xyzw``.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = [
    "rot6d_to_matrix",
    "matrix_to_rot6d",
    "euler_sxyz_to_matrix",
    "matrix_to_euler_sxyz",
    "axis_angle_to_matrix",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_mul",
    "quat_to_mat",
    "mat_to_quat",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
    "matrix_to_quat_xyzw",
]

_EPS = 1e-12


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3). Columns: b1 = a1/|a1|, b2 = GS(a2 against b1), b3 = b1 x b2."""
    if x.shape[-1] != 6:
        raise ValueError(f"rot6d_to_matrix expects (..., 6), got {tuple(x.shape)}")
    a1 = x[..., 0:3]
    a2 = x[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    a2p = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2p / a2p.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns of R, concatenated."""
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_rot6d expects (..., 3, 3), got {tuple(R.shape)}")
    return torch.cat((R[..., :, 0], R[..., :, 1]), dim=-1)


def euler_sxyz_to_matrix(euler: torch.Tensor) -> torch.Tensor:
    """(..., 3) static-xyz angles (a, b, c) -> R = Rz(c) Ry(b) Rx(a), (..., 3, 3)."""
    if euler.shape[-1] != 3:
        raise ValueError(f"euler_sxyz_to_matrix expects (..., 3), got {tuple(euler.shape)}")
    a, b, c = euler.unbind(-1)
    ca, sa = torch.cos(a), torch.sin(a)
    cb, sb = torch.cos(b), torch.sin(b)
    cc, sc = torch.cos(c), torch.sin(c)
    r00 = cc * cb
    r01 = cc * sb * sa - sc * ca
    r02 = cc * sb * ca + sc * sa
    r10 = sc * cb
    r11 = sc * sb * sa + cc * ca
    r12 = sc * sb * ca - cc * sa
    r20 = -sb
    r21 = cb * sa
    r22 = cb * ca
    return torch.stack(
        (
            torch.stack((r00, r01, r02), -1),
            torch.stack((r10, r11, r12), -1),
            torch.stack((r20, r21, r22), -1),
        ),
        dim=-2,
    )


def matrix_to_euler_sxyz(R: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """(..., 3, 3) -> (..., 3) static-xyz angles, the same branch choices as transforms3d.

    a, c in (-pi, pi], b in [-pi/2, pi/2]. At gimbal lock (cos b ~ 0) c is set to 0.
    """
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_euler_sxyz expects (..., 3, 3), got {tuple(R.shape)}")
    cy = torch.sqrt(R[..., 0, 0] ** 2 + R[..., 1, 0] ** 2)
    regular = cy > eps
    ay = torch.atan2(-R[..., 2, 0], cy)
    ax_r = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    az_r = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    ax_s = torch.atan2(-R[..., 1, 2], R[..., 1, 1])
    ax = torch.where(regular, ax_r, ax_s)
    az = torch.where(regular, az_r, torch.zeros_like(az_r))
    return torch.stack((ax, ay, az), dim=-1)


def axis_angle_to_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues. axis (..., 3) (normalised here), angle (...) -> (..., 3, 3)."""
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack(
        (
            torch.stack((zero, -z, y), -1),
            torch.stack((z, zero, -x), -1),
            torch.stack((-y, x, zero), -1),
        ),
        dim=-2,
    )
    s = torch.sin(angle)[..., None, None]
    c = torch.cos(angle)[..., None, None]
    eye = torch.eye(3, dtype=K.dtype, device=K.device).expand(K.shape)
    return eye + s * K + (1.0 - c) * (K @ K)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (w, x, y, z), normalised here -> (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
            torch.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
            torch.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1),
        ),
        dim=-2,
    )


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) proper rotation -> (..., 4) unit quaternion (w, x, y, z) with w >= 0.

    Shepperd's method (branch on the largest diagonal term); not meant for gradients.
    """
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = torch.stack(
        (
            torch.stack((1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]), -1),
            torch.stack((R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]), -1),
            torch.stack((R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1]), -1),
            torch.stack((R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22), -1),
        ),
        dim=-2,
    )  # (..., 4 candidates, 4)
    key = torch.stack((tr, m00, m11, m22), -1)
    idx = key.argmax(-1)
    q = torch.gather(cands, -2, idx[..., None, None].expand(*idx.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return torch.where(q[..., :1] < 0, -q, q)


# ---------------------------------------------------------------------------------------------
# numpy helpers for single quaternions (w x y z), as model files need them


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of two quaternions (w, x, y, z) (numpy (4,))."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(4,) quaternion (w, x, y, z), normalised here -> (3, 3) float64 (numpy; :func:`quat_to_matrix` batched in torch)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion (w, x, y, z), w >= 0 (numpy; Shepperd's method as :func:`matrix_to_quat`)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    cands = np.array(
        [
            [1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]],
            [R[2, 1] - R[1, 2], 1 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]],
            [R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1]],
            [R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 - R[0, 0] - R[1, 1] + R[2, 2]],
        ]
    )
    q = cands[int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))]
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0 else q


# ---------------------------------------------------------------------------------------------
# the (x, y, z, w) boundary: Warp transforms and scipy


def wxyz_to_xyzw(q):
    """(..., 4) quaternions (w, x, y, z) -> (x, y, z, w) (numpy), the order Warp and scipy use."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def xyzw_to_wxyz(q):
    """(..., 4) quaternions (x, y, z, w) of Warp or scipy -> the project's (w, x, y, z) (numpy)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 4) unit quaternions (x, y, z, w) for Warp transforms, by scipy's
    ``Rotation.from_matrix(R).as_quat()`` (the simulator's convention since it was written; its sign
    is scipy's, not the w >= 0 of :func:`matrix_to_quat`)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()

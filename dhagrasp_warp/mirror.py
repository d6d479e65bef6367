"""Pseudo-symmetry plane of an object (SymOpt step 1, paper Sec. III-A).

Centre the object point cloud, reflect it across the x, y and z planes through the centre, and
keep the plane whose reflection has the smallest Chamfer distance to the original.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

AXES = "xyz"


@dataclass(frozen=True)
class MirrorPlane:
    """The plane through ``center`` with unit ``normal`` (a coordinate axis) and its score."""

    axis: int                 # 0, 1, 2 for the x, y, z plane (normal along that axis)
    center: np.ndarray        # (3,) the point cloud's centroid, in the object frame
    chamfer: np.ndarray       # (3,) Chamfer distance of the reflection across x, y, z

    @property
    def normal(self) -> np.ndarray:
        return np.eye(3)[self.axis]

    @property
    def reflection(self) -> np.ndarray:
        """S = I - 2 n n^T."""
        n = self.normal
        return np.eye(3) - 2.0 * np.outer(n, n)

    def to_json(self) -> dict:
        return {
            "axis": AXES[self.axis],
            "normal": self.normal.tolist(),
            "center": self.center.tolist(),
            "chamfer": dict(zip(AXES, self.chamfer.tolist())),
        }


def surface_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted centroid of a triangle surface: the mean of a uniform surface sample, exactly."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return (tri.mean(axis=1) * area[:, None]).sum(0) / area.sum()


def find_mirror_plane(points: np.ndarray, device: str = "cpu", center: np.ndarray | None = None) -> MirrorPlane:
    """Pick the axis plane through ``center`` (default: the centroid of ``points`` (N, 3)) whose
    reflection of the points has the smallest Chamfer distance to them."""
    from .energies import chamfer_distance

    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"find_mirror_plane expects points of shape (N, 3), got {points.shape}")
    center = points.mean(axis=0) if center is None else np.asarray(center, dtype=np.float64)
    p = torch.as_tensor(points - center, dtype=torch.float32, device=device)
    flips = 1.0 - 2.0 * torch.eye(3, device=device)  # row k flips coordinate k
    reflected = p[None] * flips[:, None, :]           # (3, N, 3)
    chamfer = chamfer_distance(reflected, p[None].expand(3, -1, -1).contiguous())
    chamfer = chamfer.detach().cpu().numpy().astype(np.float64)
    return MirrorPlane(axis=int(np.argmin(chamfer)), center=center, chamfer=chamfer)

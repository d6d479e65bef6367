"""The hand's collision primitives (capsules and boxes of the MJCF) as an analytic signed distance.

DexGraspNet optimised and filtered its grasps against these primitives, not the visual meshes:
its E_pen is the sum, over object surface points, of their depth inside the hand's collision
geometry, and grasps are kept when E_pen < 1 mm. ``e_pen`` reproduces that measure so SymOpt can
filter source grasps the way they were made (see docs/symopt.md).
"""

from __future__ import annotations

import numpy as np
import torch

from .rotation import quat_to_matrix


class HandCollision:
    """Collision capsules/boxes of a :class:`~dhagrasp_warp.hand.ShadowHand`, stacked for batching."""

    def __init__(self, hand):
        link, rot, pos, kind, size = [], [], [], [], []
        for li, geoms in enumerate(hand.collision_geoms):
            for g in geoms:
                link.append(li)
                rot.append(quat_to_matrix(torch.as_tensor(np.asarray(g["quat"], dtype=np.float64))).numpy())
                pos.append(np.asarray(g["pos"], dtype=np.float64))
                s = np.zeros(3)
                s[: len(g["size"])] = g["size"]
                size.append(s)
                kind.append(0 if g["type"] == "capsule" else 1)
        if not link:
            raise ValueError("hand has no collision geometry")
        dev = hand.device
        self.link = torch.as_tensor(link, device=dev)
        self.rot = torch.as_tensor(np.stack(rot), dtype=torch.float32, device=dev)    # (G, 3, 3) geom in link
        self.pos = torch.as_tensor(np.stack(pos), dtype=torch.float32, device=dev)    # (G, 3)
        self.size = torch.as_tensor(np.stack(size), dtype=torch.float32, device=dev)  # capsule (r, h), box half sizes
        self.is_box = torch.as_tensor(kind, device=dev).bool()

    def signed_distance(self, points: torch.Tensor, link_T: torch.Tensor) -> torch.Tensor:
        """Signed distance (negative inside) of world ``points`` (B, M, 3) to the union of the geoms.

        ``link_T`` (B, L, 4, 4) are the hand's link transforms (``ShadowHand.link_transforms``).
        """
        R = link_T[:, self.link, :3, :3] @ self.rot                                   # (B, G, 3, 3)
        p = (link_T[:, self.link, :3, :3] @ self.pos[..., None])[..., 0] + link_T[:, self.link, :3, 3]
        q = torch.einsum("bgji,bmgj->bmgi", R, points[:, :, None, :] - p[:, None])     # (B, M, G, 3) local
        r, h = self.size[:, 0], self.size[:, 1]
        axis_pt = torch.zeros_like(q)
        axis_pt[..., 2] = torch.maximum(torch.minimum(q[..., 2], h), -h)
        d_capsule = (q - axis_pt).norm(dim=-1) - r
        e = q.abs() - self.size
        d_box = e.clamp_min(0).norm(dim=-1) + e.max(dim=-1).values.clamp_max(0)
        d = torch.where(self.is_box, d_box, d_capsule)
        return d.min(dim=-1).values


def e_pen(collision: HandCollision, object_points: torch.Tensor, link_T: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """DexGraspNet's E_pen: sum over object points (B, M, 3) of their depth inside the hand -> (B,)."""
    out = [
        (-collision.signed_distance(object_points[i : i + chunk], link_T[i : i + chunk])).clamp_min(0).sum(-1)
        for i in range(0, len(link_T), chunk)
    ]
    return torch.cat(out)

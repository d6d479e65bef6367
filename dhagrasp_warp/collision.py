"""The hand's collision primitives (capsules and boxes of the MJCF) as an analytic signed distance.

DexGraspNet optimised and filtered its grasps against these primitives, not the visual meshes:
its E_pen is the sum, over object surface points, of their depth inside the hand's collision
geometry, and grasps are kept when E_pen < 1 mm. ``e_pen`` reproduces that measure so SymOpt can
filter source grasps the way they were made (see docs/symopt.md).

The same primitives are the hand the simulator holds the object with (docs/validation.md), so the
contacts that count for holding are measured on them: ``link_contact_distance`` gives each link's
distance to the object (capsules by their axis, boxes by their surface), and ``opposed_contact`` is
SymOpt's contact rule on it (docs/symopt.md).
"""

from __future__ import annotations

import numpy as np
import torch

from ._hand_assets import HandPart
from .energies import CULL_SLACK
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
        self.num_links = len(hand.collision_geoms)
        self.link_parts = torch.as_tensor(hand.link_parts, device=dev)  # HandPart of each link
        self._samples = {}                                                # contact_samples per spacing

    def contact_samples(self, axis_spacing: float = 5.0e-4, face_spacing: float = 2.0e-3,
                        edge_spacing: float | None = None):
        """Points that measure each geom's distance to an object: (P, 3) link-frame points, (P,) their
        link, (P,) an offset to subtract from a point's distance. A capsule is its axis sampled
        ``axis_spacing`` apart, offset by its radius (exact on the samples: a capsule is the set of
        points within r of its axis); a box is its surface, faces on a ``face_spacing`` grid and edges
        ``edge_spacing`` (default ``axis_spacing``) apart, offset 0. Built once per spacing (cached;
        the tensors are shared, read-only)."""
        edge_spacing = axis_spacing if edge_spacing is None else edge_spacing
        key = (axis_spacing, face_spacing, edge_spacing)
        if key not in self._samples:
            self._samples[key] = self._build_samples(axis_spacing, face_spacing, edge_spacing)
        return self._samples[key]

    def _build_samples(self, axis_spacing: float, face_spacing: float, edge_spacing: float):
        pts, link, off = [], [], []
        for g in range(len(self.link)):
            size = self.size[g].double().cpu().numpy()
            if bool(self.is_box[g]):
                local = _box_surface(size, face_spacing, edge_spacing)
                offset = 0.0
            else:
                n = int(np.ceil(2 * size[1] / axis_spacing)) + 1
                local = np.stack((np.zeros(n), np.zeros(n), np.linspace(-size[1], size[1], n)), 1)
                offset = float(size[0])
            R, t = self.rot[g].double().cpu().numpy(), self.pos[g].double().cpu().numpy()
            pts.append(local @ R.T + t)
            link.append(np.full(len(local), int(self.link[g])))
            off.append(np.full(len(local), offset))
        dev = self.link.device
        return (torch.as_tensor(np.concatenate(pts), dtype=torch.float32, device=dev),
                torch.as_tensor(np.concatenate(link), device=dev),
                torch.as_tensor(np.concatenate(off), dtype=torch.float32, device=dev))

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


def _box_surface(half: np.ndarray, face_spacing: float, edge_spacing: float) -> np.ndarray:
    """Points on the surface of a box of half sizes ``half``: each face on a grid, its edges denser."""
    out = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu = np.linspace(-half[u], half[u], int(np.ceil(2 * half[u] / face_spacing)) + 1)
        gv = np.linspace(-half[v], half[v], int(np.ceil(2 * half[v] / face_spacing)) + 1)
        U, V = (x.ravel() for x in np.meshgrid(gu, gv, indexing="ij"))
        for sign in (-1.0, 1.0):
            face = np.zeros((len(U), 3))
            face[:, axis], face[:, u], face[:, v] = sign * half[axis], U, V
            out.append(face)
        e = np.linspace(-half[axis], half[axis], int(np.ceil(2 * half[axis] / edge_spacing)) + 1)
        for su in (-1.0, 1.0):
            for sv in (-1.0, 1.0):
                edge = np.zeros((len(e), 3))
                edge[:, axis], edge[:, u], edge[:, v] = e, su * half[u], sv * half[v]
                out.append(edge)
    return np.concatenate(out)


def _sample_points(samples, link_T: torch.Tensor) -> torch.Tensor:
    """World positions (B, P, 3) of :meth:`HandCollision.contact_samples` under link transforms (B, L, 4, 4)."""
    local, link, _ = samples
    T = link_T[:, link]
    # R q + t written out element-wise (a batched matrix product's bits depend on the batch's shape on a GPU)
    return T[..., :3, 0] * local[:, 0, None] + T[..., :3, 1] * local[:, 1, None] + T[..., :3, 2] * local[:, 2, None] \
        + T[..., :3, 3]


def link_contact_distance(collision: HandCollision, samples, object_sdf, link_T: torch.Tensor) -> torch.Tensor:
    """Each link's signed distance to the object (B, L), measured on its collision primitives: the
    minimum over the link's ``samples`` (:meth:`HandCollision.contact_samples`) of the object's signed
    distance minus the sample's offset; ``inf`` for a link without primitives. ``object_sdf`` maps
    world points (B, P, 3) to signed distances (B, P) (negative inside); ``link_T`` (B, L, 4, 4)."""
    _, link, offset = samples
    d = object_sdf(_sample_points(samples, link_T)) - offset
    out = torch.full((len(link_T), collision.num_links), float("inf"), dtype=d.dtype, device=d.device)
    return out.scatter_reduce(1, link.expand(len(link_T), -1), d, reduce="amin", include_self=True)


def link_contacts(collision: HandCollision, samples, sdf, scale: torch.Tensor, link_T: torch.Tensor,
                  within: float | None = None):
    """Each link's contact with the object ``sdf`` (a unit-scale :class:`~dhagrasp_warp.energies.MeshSDF`) at
    scales (B,), measured on its collision primitives: its distance (B, L) as :func:`link_contact_distance`
    (``inf`` without primitives), and the object's surface point (B, L, 3) nearest the link's closest sample
    with the inward unit normal there (B, L, 3). No gradient. ``within`` (m): only links closer than that
    are wanted; a link surely farther gets distance ``inf`` and point and normal 0, its samples unqueried
    (:meth:`~dhagrasp_warp.energies.MeshSDF.near`); the others the same values, bit for bit."""
    _, link, offset = samples
    with torch.no_grad():
        world = _sample_points(samples, link_T)
        s = scale[:, None]
        if within is None:
            d = s * sdf(world / s[..., None]) - offset
        else:   # a sample is wanted while its primitive's surface (offset nearer) may lie within ``within``
            r = (within + (float(offset.max()) if offset.numel() else 0.0)) * (1.0 + CULL_SLACK) / scale
            d = s * sdf.near(world / s[..., None], r) - offset
        B, L = len(link_T), collision.num_links
        dist = torch.full((B, L), float("inf"), dtype=d.dtype, device=d.device)
        best = torch.zeros(B, L, dtype=torch.long, device=d.device)
        for k in torch.unique(link).tolist():
            dist[:, k], arg = torch.where(link == k, d, torch.full_like(d, float("inf"))).min(-1)
            best[:, k] = arg
        nearest = torch.gather(world, 1, best[..., None].expand(-1, -1, 3))
        closest, normal = sdf.closest(nearest / s[..., None])
        closest, normal = closest * s[..., None], -normal
        if within is not None:   # links beyond it: no contact (their nearest sample was not measured)
            far = ~(dist <= within)
            dist = dist.masked_fill(far, float("inf"))
            closest, normal = closest.masked_fill(far[..., None], 0.0), normal.masked_fill(far[..., None], 0.0)
    return dist, closest, normal


def opposed_contact(link_distance: torch.Tensor, link_parts: torch.Tensor, tolerance: float,
                    min_links: int) -> torch.Tensor:
    """SymOpt's contact rule per hand (B,) bool: the thumb and at least one other finger touch the
    object (a link within ``tolerance``), with at least ``min_links`` links touching in all."""
    touch = link_distance <= tolerance
    thumb = (touch & (link_parts == int(HandPart.THUMB))).any(-1)
    finger = (touch & (link_parts >= int(HandPart.INDEX)) & (link_parts <= int(HandPart.LITTLE))).any(-1)
    return thumb & finger & (touch.sum(-1) >= min_links)


def e_pen(collision: HandCollision, object_points: torch.Tensor, link_T: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """DexGraspNet's E_pen: sum over object points (B, M, 3) of their depth inside the hand -> (B,)."""
    out = [
        (-collision.signed_distance(object_points[i : i + chunk], link_T[i : i + chunk])).clamp_min(0).sum(-1)
        for i in range(0, len(link_T), chunk)
    ]
    return torch.cat(out)

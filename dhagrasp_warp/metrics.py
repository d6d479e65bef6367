"""The paper's evaluation metrics (DHAGrasp Sec. V, Tables III-V), per grasp, batched over grasps.

- Q1 (UniDexGrasp's definition, see docs/metrics.md): one contact per hand link, the link's surface
  point nearest the object, kept if within ``contact_distance`` (1 cm); at the object's closest
  surface point c with inward normal n, a friction cone of 8 edges f = n + mu (cos t u + sin t v)
  (mu = 1, not normalised) gives wrenches [f; 10 (c x f)] about the object origin; with the zero
  wrench added, Q1 = min(1, min over convex-hull facets a.x + b = 0 of |b| / |a|), 0 when Qhull
  fails (fewer than 7 affinely independent wrenches: no force closure) or when the hand penetrates
  the object deeper than ``max_penetration`` (5 mm). Q1r, Q1l per hand; Q1t on both hands' contacts.
- balance friction (SymOpt's acceptance, :func:`~dhagrasp_warp.balance.balance_friction`, re-exported here): the
  least friction coefficient at which a grasp's contacts can hold each other in equilibrium, every normal force at
  least a share of their mean.
- pen_ro / pen_lo: largest depth of a hand's surface points inside the object.
- pen_rl vol: volume of the right-left hand intersection, by counting the points of a regular grid
  (``grid_spacing``) inside both hands (winding-number :class:`~dhagrasp_warp.energies.HandSDF`).
- sigma: diversity, mean over grasp pairs of the mean distance between corresponding hand vertices.
- semantic rules (dir_s, dir_d, grasp_s, grasp_d): on a small target part at least two fingers
  touch it (or their affordance directions point at it); on the large part the thumb and one
  other finger do. A part is large when it has the largest surface area of the object's parts.

Lengths here are metres; :mod:`dhagrasp_warp.evaluate` reports cm and cm^3 as the paper does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from .balance import BALANCE_MAX_MU, balance_friction, balance_frictions, tangent_basis, warm_balance_pool  # noqa: F401
from .hand import HandPart
from .pose import POSE_DIM


@dataclass(frozen=True)
class MetricsConfig:
    """Metric settings (metres); defaults are the paper's / UniDexGrasp's."""

    mu: float = 1.0  # friction coefficient of the Q1 cones
    n_edges: int = 8  # friction-cone edges
    torque_weight: float = 10.0  # wrench = [f; torque_weight * (c x f)]
    contact_distance: float = 0.01  # a link's nearest point counts as a contact within this distance
    max_penetration: float = 0.005  # Q1 = 0 above this hand-object penetration depth
    grid_spacing: float = 2.0e-3  # pen_rl vol grid step

    def __post_init__(self):
        for name in ("mu", "torque_weight", "contact_distance", "max_penetration", "grid_spacing"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MetricsConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.n_edges < 3:
            raise ValueError(f"MetricsConfig.n_edges must be >= 3, got {self.n_edges}")

    def to_json(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------ Q1


def friction_cone_wrenches(points, normals, mu: float = 1.0, n_edges: int = 8,
                           torque_weight: float = 10.0) -> np.ndarray:
    """(K * n_edges, 6) wrenches [f; torque_weight (p x f)] of the cone edges at contacts
    ``points`` (K, 3) with unit inward ``normals`` (K, 3): f = n + mu (cos t u + sin t v)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    u, v = tangent_basis(n)
    t = 2.0 * np.pi * np.arange(n_edges) / n_edges
    f = n[:, None] + mu * (np.cos(t)[None, :, None] * u[:, None] + np.sin(t)[None, :, None] * v[:, None])
    tau = torque_weight * np.cross(np.broadcast_to(p[:, None], f.shape), f)
    return np.concatenate((f, tau), axis=-1).reshape(-1, 6)


def q1_from_wrenches(wrenches: np.ndarray) -> float:
    """min(1, distance from the origin to the boundary of conv(wrenches + {0})); 0 if Qhull fails."""
    from scipy.spatial import ConvexHull, QhullError

    w = np.asarray(wrenches, dtype=np.float64).reshape(-1, 6)
    if len(w) < 6 or not np.isfinite(w).all():
        return 0.0
    try:
        hull = ConvexHull(np.concatenate((np.zeros((1, 6)), w)))
    except (QhullError, ValueError):
        return 0.0
    a, b = hull.equations[:, :-1], hull.equations[:, -1]
    return float(min(1.0, np.min(np.abs(b) / np.linalg.norm(a, axis=1))))


def q1_from_contacts(points, normals, mu: float = 1.0, n_edges: int = 8, torque_weight: float = 10.0) -> float:
    """Q1 of point contacts ``points`` (K, 3) with inward unit ``normals`` (K, 3), origin as torque
    reference (no penetration test here)."""
    if len(np.asarray(points).reshape(-1, 3)) == 0:
        return 0.0
    return q1_from_wrenches(friction_cone_wrenches(points, normals, mu, n_edges, torque_weight))


@dataclass
class HandObject:
    """One hand against the object for B grasps (metres, object frame)."""

    penetration: torch.Tensor  # (B,) largest depth of the hand's surface points inside the object
    contact_points: torch.Tensor  # (B, L, 3) per link: the object surface point nearest the link
    contact_normals: torch.Tensor  # (B, L, 3) inward unit normals there
    contact_valid: torch.Tensor  # (B, L) bool: the link is within contact_distance


@torch.no_grad()
def hand_object(hand, sdf, pose: torch.Tensor, scale: torch.Tensor, cfg: MetricsConfig = MetricsConfig(),
                chunk: int = 128) -> HandObject:
    """Penetration depth and per-link contacts of ``hand`` posed by ``pose`` (B, 31) on the object
    whose normalised mesh is ``sdf`` (a :class:`~dhagrasp_warp.energies.MeshSDF`) times ``scale`` (B,).

    Signed distances scale linearly, so one mesh serves every scale: d(x) = s d_1(x / s).
    """
    if pose.dim() != 2 or pose.shape[1] != POSE_DIM or scale.shape != pose.shape[:1]:
        raise ValueError(f"hand_object: expected pose (B, {POSE_DIM}) and scale (B,), got {tuple(pose.shape)} "
                         f"and {tuple(scale.shape)}")
    L = hand.n_links
    link_mask = hand.point_link[None, :] == torch.arange(L, device=hand.device)[:, None]  # (L, N)
    out = []
    for i in range(0, len(pose), chunk):
        s = scale[i:i + chunk].to(torch.float32)[:, None]
        x = hand.surface_points(pose[i:i + chunk]) / s[..., None]  # (b, N, 3) normalised frame
        d = sdf(x) * s  # (b, N) metres
        dl, idx = torch.where(link_mask, d[:, None, :], torch.full_like(d[:, None, :], float("inf"))).min(-1)
        nearest = torch.gather(x, 1, idx[..., None].expand(-1, -1, 3))  # (b, L, 3)
        c, n = sdf.closest(nearest)
        out.append((d.min(-1).values.neg().clamp_min(0), c * s[..., None], -n, dl < cfg.contact_distance))
    pen, c, n, valid = (torch.cat(z) for z in zip(*out))
    return HandObject(pen, c, n, valid)


def q1_batch(hands: list[HandObject], cfg: MetricsConfig = MetricsConfig()) -> np.ndarray:
    """(B,) Q1 of the valid contacts of all ``hands`` together (one HandObject: per hand), 0
    where any of them penetrates deeper than ``cfg.max_penetration``."""
    pen = torch.stack([h.penetration for h in hands]).amax(0).cpu().numpy()
    pts = torch.cat([h.contact_points for h in hands], 1).cpu().numpy()
    nrm = torch.cat([h.contact_normals for h in hands], 1).cpu().numpy()
    ok = torch.cat([h.contact_valid for h in hands], 1).cpu().numpy()
    q = np.zeros(len(pen))
    for b in np.flatnonzero(pen <= cfg.max_penetration):
        q[b] = q1_from_contacts(pts[b][ok[b]], nrm[b][ok[b]], cfg.mu, cfg.n_edges, cfg.torque_weight)
    return q


# ------------------------------------------------------------------------- penetration volume


def _link_world_boxes(hsdf, link_T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, L, 3) lower and upper corners of world boxes holding each link mesh of a posed hand
    (the padded link-frame boxes of :class:`~dhagrasp_warp.energies.HandSDF`, transformed)."""
    lo = torch.as_tensor(hsdf.links.lower.numpy(), device=link_T.device)
    hi = torch.as_tensor(hsdf.links.upper.numpy(), device=link_T.device)
    corners = torch.stack([torch.where(torch.tensor(m, device=link_T.device).bool(), hi, lo)
                           for m in np.ndindex(2, 2, 2)], 1)  # (L, 8, 3)
    world = torch.einsum("blij,lkj->blki", link_T[..., :3, :3], corners) + link_T[..., None, :3, 3]
    return world.amin(2), world.amax(2)


def _candidate_cells(box_a, box_b, origin: torch.Tensor, spacing: float) -> torch.Tensor:
    """(n, 3) integer cells (centre origin + spacing (i + 0.5)) of one grasp that lie in the overlap
    of a link box of hand a and a link box of hand b: the only cells that can be inside both."""
    lo = torch.maximum(box_a[0][:, None], box_b[0][None])
    hi = torch.minimum(box_a[1][:, None], box_b[1][None])  # (La, Lb, 3)
    ok = (hi > lo).all(-1)
    if not ok.any():
        return torch.zeros(0, 3, dtype=torch.long, device=origin.device)
    first = torch.floor((lo[ok] - origin) / spacing).long().clamp_min(0)
    last = torch.ceil((hi[ok] - origin) / spacing).long()
    size = (last.amax(0) + 1).cpu()  # cells per axis; a linear index makes the union a 1-D unique
    keys = [(torch.arange(int(f[0]), int(e[0]))[:, None, None] * size[1]
             + torch.arange(int(f[1]), int(e[1]))[None, :, None]) * size[2]
            + torch.arange(int(f[2]), int(e[2]))[None, None, :] for f, e in zip(first.cpu(), last.cpu())]
    key = torch.unique(torch.cat([k.reshape(-1) for k in keys])).to(origin.device)
    return torch.stack((key // (size[1] * size[2]), (key // size[2]) % size[1], key % size[2]), dim=-1)


@torch.no_grad()
def penetration_volume(hsdf_a, link_T_a: torch.Tensor, hsdf_b, link_T_b: torch.Tensor,
                       spacing: float = 2.0e-3, budget: int = 1 << 22) -> torch.Tensor:
    """pen_rl vol: (B,) volume (m^3) of the intersection of two posed hands (HandSDF + link
    transforms (B, L, 4, 4) each): the number of cells of a grid of step ``spacing`` whose centres
    lie inside both hands (depth > 0 in both), times the cell volume.

    Only cells where a link box of each hand overlaps are queried, grasps padded to the largest
    count of a group (about ``budget`` points per launch); padding, and points outside hand a for
    the second query, are moved far away, where the kernel's box culling skips them.
    """
    if link_T_a.shape[0] != link_T_b.shape[0]:
        raise ValueError(f"penetration_volume: {link_T_a.shape[0]} and {link_T_b.shape[0]} grasps differ")
    if not spacing > 0:
        raise ValueError(f"penetration_volume: spacing must be > 0, got {spacing}")
    Ta, Tb = link_T_a.to(torch.float32).contiguous(), link_T_b.to(torch.float32).contiguous()
    box_a, box_b = _link_world_boxes(hsdf_a, Ta), _link_world_boxes(hsdf_b, Tb)
    origin = torch.minimum(box_a[0].amin(1), box_b[0].amin(1))  # (B, 3)
    cells = [_candidate_cells((box_a[0][g], box_a[1][g]), (box_b[0][g], box_b[1][g]), origin[g], spacing)
             for g in range(len(Ta))]
    counts = np.array([len(c) for c in cells])
    volume = torch.zeros(len(Ta), dtype=torch.float64)
    start = 0
    while start < len(Ta):
        stop = start + 1
        while stop < len(Ta) and (stop + 1 - start) * counts[start:stop + 1].max() <= budget:
            stop += 1
        n = int(counts[start:stop].max())
        if n > 0:
            far = origin.new_full((stop - start, n, 3), 1.0e3)
            for g in range(start, stop):
                far[g - start, : counts[g]] = origin[g] + spacing * (0.5 + cells[g].to(origin.dtype))
            p = far.contiguous()
            inside_a = hsdf_a.depth(p, Ta[start:stop]) > 0
            q = torch.where(inside_a[..., None], p, torch.full_like(p, 1.0e3)).contiguous()
            both = inside_a & (hsdf_b.depth(q, Tb[start:stop]) > 0)
            volume[start:stop] = both.sum(-1).cpu().to(torch.float64) * spacing**3
        start = stop
    return volume


# ------------------------------------------------------------------------------------ diversity


@torch.no_grad()
def diversity(vertices: torch.Tensor) -> float:
    """sigma: mean over pairs i < j of the mean over vertices of |V_i - V_j| for (K, V, 3) hand
    vertices of K grasps (same units as the input); nan for K < 2."""
    K = vertices.shape[0]
    if K < 2:
        return float("nan")
    v = vertices.to(torch.float64)
    total = sum(float((v[i + 1:] - v[i]).norm(dim=-1).mean(-1).sum()) for i in range(K - 1))
    return total / (K * (K - 1) / 2)


# ------------------------------------------------------------------------------ semantic rules

FINGERS = (HandPart.THUMB, HandPart.INDEX, HandPart.MIDDLE, HandPart.RING, HandPart.LITTLE)


def part_areas(obj) -> np.ndarray:
    """(P,) surface area of each labelled part of ``obj`` (normalised units)."""
    if obj.face_part is None:
        raise ValueError(f"{obj.code}: object has no part labels")
    tri = obj.vertices[obj.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return np.bincount(obj.face_part, weights=area, minlength=len(obj.part_names))


def semantic_rule(on_target: torch.Tensor, small: torch.Tensor) -> torch.Tensor:
    """(...,) bool: the paper's rule for hand parts ``on_target`` (..., 6) bool (HandPart order)
    touching / pointing at the target part; ``small`` (...,) says the target is a small part.
    Small: at least two fingers. Large: the thumb and at least one other finger."""
    fingers = on_target[..., : len(FINGERS)]
    two = fingers.sum(-1) >= 2
    thumb_and_other = fingers[..., HandPart.THUMB] & (fingers[..., HandPart.INDEX:].sum(-1) >= 1)
    return torch.where(small, two, thumb_and_other)


def parts_touching(part: torch.Tensor, point_part: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 6) bool: hand part k has a contact point (part map, (B, N)) on object part ``target``
    (B,), given each object point's part ``point_part`` (N,) or (B, N)."""
    on = point_part.expand_as(part) == target[:, None]
    hit = torch.nn.functional.one_hot(part, len(HandPart) + 1)[..., : len(HandPart)].bool() & on[..., None]
    return hit.any(dim=1)


@torch.no_grad()
def directions_hitting(sdf, directions: torch.Tensor, mask: torch.Tensor, centre: torch.Tensor,
                       points: torch.Tensor, point_part: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 6) bool: the ray from ``centre`` (B, 3) along affordance direction k (B, 6, 3), where
    ``mask`` (B, 6), leaves the object (``sdf``, same frame) for the last time on part ``target`` (B,).

    The last crossing (found by a ray cast back from far out) is used, not the first: a ray from
    inside a union of parts first meets the inner faces of the part it starts in. The crossing's
    part is that of the nearest of the labelled object ``points`` (N, 3) / ``point_part`` (N,).
    """
    d = torch.nn.functional.normalize(torch.where(mask[..., None], directions, torch.ones_like(directions)), dim=-1)
    far = 2.0 * float((points[None] - centre[:, None]).norm(dim=-1).max()) + 1.0
    origin = centre[:, None, :] + far * d
    hit, t = sdf.ray_hits(origin.contiguous(), (-d).contiguous())
    nearest = torch.cdist(hit.reshape(-1, 3).to(points.dtype), points).argmin(-1).reshape(t.shape)
    return mask & torch.isfinite(t) & (t < far) & (point_part[nearest] == target[:, None])

"""Energies of single-hand seed grasp synthesis (DexGraspNet's formulation, on the Warp kernels).

E = E_fc + w_dis E_dis + w_pen E_pen + w_spen E_spen + E_joints (DexGraspNet: 100, 100, 10), with

- E_fc: force-closure residual of the n selected contacts x_i with the object's outward normals
  n_i at their closest surface points, |sum_i n_i|^2 + |sum_i x_i x n_i|^2 = |G n|^2 (unit
  normal forces with zero net wrench; x about the object origin);
- E_dis: sum_i of the distance of x_i to the object surface;
- E_pen: penetration of the hand's collision primitives (capsules, boxes) into the object;
- E_spen: self-penetration, overlap of spheres on the primitives of links that do not touch at rest;
- E_joints: sum of joint-limit violations.

Each term is a function of :mod:`dhagrasp_warp.terms`; ``SeedEnergy`` composes them.

Contact candidates (``contact_candidates``) are hand surface points that face the grasp pocket in
the relaxed grasp, moved onto the collision primitives: the fingers' palmar sides, the thumb pad,
a few palm points.

E_pen in the search is a surrogate on spheres along the primitives (``collision_spheres``): the sum
over spheres of max(0, radius - sdf(centre)), B x K Warp closest-point queries per step. DexGraspNet's
own measure (object surface points inside the primitives, ``terms.e_pen_capsules``) tests B x M x G
point-primitive pairs, six times the cost of a whole search step on the CPU here (docs/seed.md);
``measure`` evaluates it exactly for the keep filter and the stored E_pen.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch

from .collision import HandCollision
from .energies import MeshSDF, RowSDF
from .hand import JOINT_NAMES, ShadowHand
from .pose import JOINTS
from .rotation import matrix_to_rot6d, quat_to_matrix
from .terms import (contact_distance, e_pen_capsules, e_pen_spheres, force_closure, joint_violation,
                    self_penetration)

RELAXED_JOINTS = {"J3": 0.0, "J2": 0.3, "J1": 0.5, "J0": 0.2, "LFJ4": 0.2,
                  "THJ4": 0.3, "THJ3": 1.1, "THJ2": 0.0, "THJ1": -0.2, "THJ0": -0.1}
"""Joint angles (rad) of the relaxed grasp the search starts near (fingers half closed, thumb
opposed); finger joints by suffix, LFJ4 and the thumb by name."""

WEIGHTS = {"dis": 100.0, "pen": 100.0, "spen": 10.0}
"""DexGraspNet's weights w_dis, w_pen, w_spen."""


def relaxed_joints(device="cpu") -> torch.Tensor:
    """(22,) joint angles of the relaxed grasp, JOINT_NAMES order."""
    values = []
    for name in JOINT_NAMES:
        short = name.split(":")[1]
        values.append(RELAXED_JOINTS.get(short, RELAXED_JOINTS.get(short[-2:], 0.0)))
    return torch.tensor(values, device=device)


def relaxed_pose(hand: ShadowHand, batch: int = 1) -> torch.Tensor:
    """Identity palm at the origin, joints at the relaxed grasp, (batch, 31)."""
    pose = hand.canonical_pose(batch)
    pose[:, JOINTS] = relaxed_joints(hand.device).to(pose.dtype)
    return pose


def grasp_centre(hand: ShadowHand) -> torch.Tensor:
    """(3,) the centre of the grasp pocket in the palm frame: the mean of the five fingertip
    (distal link) origins and the palm's centre, in the relaxed grasp."""
    R, t = hand.link_frames(relaxed_pose(hand))
    tips = [hand.link_names.index(n) for n in hand.link_names if n.endswith("distal")]
    return torch.cat((t[0, tips], t[0, :1] + R[0, 0] @ t.new_tensor([0.01, -0.02, 0.06]))).mean(0)


def initial_poses(hand: ShadowHand, vertices: np.ndarray, n: int, generator: torch.Generator,
                  standoff=(0.02, 0.05), cone: float = math.radians(20.0), joint_jitter: float = 0.1) -> torch.Tensor:
    """(n, 31) poses around an object (physical vertices (V, 3)): the grasp pocket
    (``grasp_centre``) ``standoff`` from a random point of the convex hull, the palm normal
    (-y of the palm frame) along the inward hull normal jittered within ``cone``, a random roll
    about it, joints at the relaxed grasp plus Gaussian jitter, clamped to the limits."""
    import trimesh

    hull = trimesh.Trimesh(np.array(vertices), process=False).convex_hull
    g = generator
    dev = g.device
    tri = torch.tensor(hull.triangles, dtype=torch.float32, device=dev)
    area = torch.tensor(hull.area_faces, dtype=torch.float32, device=dev)
    face = torch.multinomial(area, n, replacement=True, generator=g)
    w = torch.rand(n, 2, generator=g, device=dev)
    w = torch.where(w.sum(1, keepdim=True) > 1, 1 - w, w)
    point = tri[face, 0] + w[:, :1] * (tri[face, 1] - tri[face, 0]) + w[:, 1:] * (tri[face, 2] - tri[face, 0])
    normal = torch.tensor(hull.face_normals, dtype=torch.float32, device=dev)[face]
    # approach a: -normal tilted by an angle uniform in solid angle within the cone
    cos_t = 1 - torch.rand(n, generator=g, device=dev) * (1 - math.cos(cone))
    phi = 2 * math.pi * torch.rand(n, generator=g, device=dev)
    u, v = _orthonormal(-normal)
    sin_t = (1 - cos_t.square()).sqrt()
    a = -normal * cos_t[:, None] + (u * phi.cos()[:, None] + v * phi.sin()[:, None]) * sin_t[:, None]
    # palm frame: y = -a, z a random unit vector orthogonal to it, x = y cross z
    roll = 2 * math.pi * torch.rand(n, generator=g, device=dev)
    u, v = _orthonormal(-a)
    z = u * roll.cos()[:, None] + v * roll.sin()[:, None]
    y = -a
    R = torch.stack((torch.cross(y, z, dim=-1), y, z), dim=-1)
    lo, hi = standoff
    standoff = lo + (hi - lo) * torch.rand(n, generator=g, device=dev)
    target = point + normal * standoff[:, None]
    t = target - (R @ grasp_centre(hand).to(dev))
    joints = relaxed_joints(dev) + joint_jitter * torch.randn(n, 22, generator=g, device=dev)
    joints = torch.maximum(torch.minimum(joints, hand.joint_upper), hand.joint_lower)
    return torch.cat((t, matrix_to_rot6d(R), joints), 1).to(hand.dtype)


def _orthonormal(a: torch.Tensor):
    """Two unit vectors (n, 3) completing the unit vectors a (n, 3) to an orthonormal basis."""
    helper = torch.where(a[:, :1].abs() < 0.9, a.new_tensor([1.0, 0, 0]), a.new_tensor([0, 1.0, 0]))
    u = torch.cross(a, helper.expand_as(a), dim=-1)
    u = u / u.norm(dim=-1, keepdim=True)
    return u, torch.cross(a, u, dim=-1)


@dataclass
class Spheres:
    """Spheres in link frames: ``link`` (K,), ``centre`` (K, 3), ``radius`` (K,) that of the
    primitive (capsule radius, box half thickness), ``pen_radius`` (K,) the radius E_pen uses
    (``collision_spheres``); ``groups`` (link, start, end) of the link-sorted spheres;
    ``pair_mask`` (K, K) 1 for the pairs checked for self-penetration (upper triangle), else 0."""

    link: torch.Tensor
    centre: torch.Tensor
    radius: torch.Tensor
    pen_radius: torch.Tensor
    groups: list[tuple[int, int, int]]
    pair_mask: torch.Tensor | None = None


def collision_spheres(hand: ShadowHand, spacing: float = 0.5, box_spacing: float = 1.0) -> Spheres:
    """Spheres along each collision capsule's axis (radius r, ``spacing * r`` apart) and on a grid
    over the mid-plane of each box's thinnest axis (r its half thickness, ``box_spacing * r``
    apart). E_pen uses r on capsules (the union then lies inside the capsule, within
    r - sqrt(r^2 - (gap / 2)^2), 0.3 mm at 0.5 r, of its surface) and, on boxes, the radius that
    makes the union contain the box (a box touches the object only when the thicker visual palm
    is deep in it). Self-penetration pairs join spheres of different links, except links whose
    spheres overlap in the open hand (neighbours at a joint)."""
    link, centre, radius, pen_radius = [], [], [], []
    for li, geoms in enumerate(hand.collision_geoms):
        for g in geoms:
            R = quat_to_matrix(torch.as_tensor(np.asarray(g["quat"], dtype=np.float64))).numpy()
            size = np.asarray(g["size"], dtype=np.float64)
            if g["type"] == "capsule":
                r, h = size[0], size[1]
                n = math.ceil(2 * h / (spacing * r)) + 1
                local = np.zeros((n, 3))
                local[:, 2] = np.linspace(-h, h, n)
                c = r
            else:
                thin = int(np.argmin(size))
                u, v = [a for a in range(3) if a != thin]
                r = size[thin]
                nu, nv = (math.ceil(2 * size[a] / (box_spacing * r)) + 1 for a in (u, v))
                gu, gv = np.meshgrid(np.linspace(-size[u], size[u], nu), np.linspace(-size[v], size[v], nv))
                local = np.zeros((nu * nv, 3))
                local[:, u], local[:, v] = gu.ravel(), gv.ravel()
                c = math.sqrt(r * r + (size[u] / (nu - 1)) ** 2 + (size[v] / (nv - 1)) ** 2)
            centre.append(local @ R.T + np.asarray(g["pos"]))
            link += [li] * len(local)
            radius += [r] * len(local)
            pen_radius += [c] * len(local)
    f = dict(dtype=hand.dtype, device=hand.device)
    ends = np.cumsum(np.bincount(link, minlength=hand.n_links))
    groups = [(li, int(e - c), int(e)) for li, (c, e) in enumerate(zip(np.diff(ends, prepend=0), ends)) if c]
    s = Spheres(torch.tensor(link, device=hand.device), torch.tensor(np.concatenate(centre), **f),
                torch.tensor(radius, **f), torch.tensor(pen_radius, **f), groups)
    with torch.no_grad():
        x = sphere_centres(hand.link_frames(hand.canonical_pose()), s)[0]
        overlap = torch.cdist(x, x) < s.radius[:, None] + s.radius[None, :]
        touching = torch.zeros(hand.n_links, hand.n_links, dtype=torch.bool, device=hand.device)
        touching[s.link[:, None].expand_as(overlap)[overlap], s.link[None, :].expand_as(overlap)[overlap]] = True
        s.pair_mask = torch.triu(~touching[s.link[:, None], s.link[None, :]], 1).to(hand.dtype)
    return s


def sphere_centres(frames, s: Spheres) -> torch.Tensor:
    """World centres (B, K, 3) of the spheres (sorted by link) for link frames (R (B, L, 3, 3), t (B, L, 3))."""
    R, t = frames
    return torch.cat([s.centre[a:b] @ R[:, li].transpose(-1, -2) + t[:, li, None] for li, a, b in s.groups], 1)


@dataclass
class Candidates:
    """Contact candidates: hand surface points ``local`` (C, 3) in the frame of link ``link`` (C,)."""

    link: torch.Tensor
    local: torch.Tensor


def contact_candidates(hand: ShadowHand, per_link: int = 8, min_cos: float = 0.5,
                       max_shift: float = 3e-3) -> Candidates:
    """Hand surface points (``ShadowHand.local_points``) whose outward normal points at the grasp
    pocket (cosine > ``min_cos``) in the relaxed grasp, at most ``per_link`` per link
    (farthest-point subsampled), moved onto the link's nearest collision primitive: the geometry
    that DexGraspNet's E_pen and the physics validation see. Points that move more than
    ``max_shift`` (where the visual mesh is far outside the primitive: most of the palm's inner
    face lies 12 mm in front of its box) and links without primitives (knuckles) are dropped."""
    pose = relaxed_pose(hand)
    p = hand.surface_points(pose)[0]
    n = hand.surface_normals(pose)[0]
    to_centre = grasp_centre(hand) - p
    facing = (n * to_centre).sum(-1) > min_cos * to_centre.norm(dim=-1)
    links, local = [], []
    for li, geoms in enumerate(hand.collision_geoms):
        idx = torch.nonzero(facing & (hand.point_link == li))[:, 0]
        if not geoms or len(idx) == 0:
            continue
        x = hand.local_points[idx[_farthest_points(hand.local_points[idx], per_link)]]
        y = torch.as_tensor(onto_primitives(x.cpu().numpy().astype(np.float64), geoms), dtype=x.dtype, device=x.device)
        x = y[(y - x).norm(dim=-1) < max_shift]
        links.append(torch.full((len(x),), li, device=hand.device))
        local.append(x)
    return Candidates(torch.cat(links), torch.cat(local))


def onto_primitives(x: np.ndarray, geoms: list[dict]) -> np.ndarray:
    """The nearest surface point (n, 3) on any of a link's collision ``geoms`` (capsule or box,
    ``ShadowHand.collision_geoms`` entries) for points x (n, 3) in the link frame."""
    best, best_d = np.zeros_like(x), np.full(len(x), np.inf)
    for g in geoms:
        R = quat_to_matrix(torch.as_tensor(np.asarray(g["quat"], dtype=np.float64))).numpy()
        u = (x - g["pos"]) @ R  # geom frame
        size = np.asarray(g["size"], dtype=np.float64)
        if g["type"] == "capsule":
            axis = np.zeros_like(u)
            axis[:, 2] = np.clip(u[:, 2], -size[1], size[1])
            radial = u - axis
            surface = axis + size[0] * radial / np.linalg.norm(radial, axis=1, keepdims=True)
        else:
            surface = np.clip(u, -size, size)
            inside = (np.abs(u) < size).all(1)
            face = np.argmin(size - np.abs(u), axis=1)
            rows = np.flatnonzero(inside)
            surface[rows, face[rows]] = np.sign(u[rows, face[rows]]) * size[face[rows]]
        d = np.linalg.norm(surface - u, axis=1)
        closer = d < best_d
        best[closer], best_d[closer] = (surface @ R.T + g["pos"])[closer], d[closer]
    return best


def _farthest_points(x: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of k points of x (n, 3) chosen by farthest-point sampling from the first point."""
    chosen = [0]
    d = (x - x[0]).norm(dim=-1)
    for _ in range(min(k, len(x)) - 1):
        chosen.append(int(d.argmax()))
        d = torch.minimum(d, (x - x[chosen[-1]]).norm(dim=-1))
    return torch.tensor(chosen, device=x.device)


def contact_points(frames, c: Candidates, index: torch.Tensor) -> torch.Tensor:
    """World positions (B, n, 3) of the candidates ``index`` (B, n) for link frames (R, t)."""
    R, t = frames
    link = c.link[index]
    b = torch.arange(index.shape[0], device=index.device)[:, None]
    return (R[b, link] @ c.local[index][..., None])[..., 0] + t[b, link]


class SeedEnergy:
    """The search energy of a batch of hands on one object (``sdf`` a :class:`MeshSDF` of the physical
    mesh, metres; :meth:`of_mesh`) or on each row's own object (a :class:`~dhagrasp_warp.energies.RowSDF`:
    many objects in one batch)."""

    def __init__(self, hand: ShadowHand, sdf, weights=None):
        self.hand = hand
        self.sdf = sdf
        self.candidates = contact_candidates(hand)
        self.spheres = collision_spheres(hand)               # E_pen: dense
        self.keypoints = collision_spheres(hand, 1.0, 2.0)    # E_spen: coarse
        self.weights = {**WEIGHTS, **(weights or {})}

    @classmethod
    def of_mesh(cls, hand: ShadowHand, vertices, faces, weights=None, name: str = "object") -> "SeedEnergy":
        """The energy on one object: physical vertices (V, 3) in metres, faces (F, 3)."""
        return cls(hand, MeshSDF(vertices, faces, hand.device, check_finite=False, name=name), weights)

    def on(self, sdf) -> "SeedEnergy":
        """The same energy (hand-side data shared) on another object or rows' objects ``sdf``."""
        out = copy.copy(self)
        out.sdf = sdf
        return out

    def rows(self, a: int, b: int) -> "SeedEnergy":
        """The energy of batch rows a..b-1 (itself when every row has the same object)."""
        return self.on(self.sdf[a:b]) if isinstance(self.sdf, RowSDF) else self

    def contact_terms(self, frames, contacts: torch.Tensor) -> dict[str, torch.Tensor]:
        """E_fc and E_dis (B,) of the candidates ``contacts`` (B, n) for link frames (R, t)."""
        x = contact_points(frames, self.candidates, contacts)
        closest, normal = self.sdf.closest(x.detach())
        # |x - closest| is MeshSDF.unsigned(x), with the same gradient, from the query E_fc needs anyway
        dis = contact_distance(x, closest)
        return {"E_fc": force_closure(x, normal), "E_dis": dis.sum(-1)}

    def candidate_state(self, frames):
        """Every candidate's position (B, C, 3), object normal (B, C, 3) and distance to the object
        (B, C) for link frames (R, t), no gradient: one query scores any number of contact sets."""
        C = len(self.candidates.link)
        x = contact_points(frames, self.candidates, torch.arange(C, device=frames[0].device).expand(len(frames[0]), C))
        closest, normal = self.sdf.closest(x.detach())
        return x.detach(), normal, (x.detach() - closest).norm(dim=-1)

    def contact_energy_of(self, state, sets: torch.Tensor) -> torch.Tensor:
        """E_fc + w_dis E_dis (B, P) of contact sets (B, P, n) from ``candidate_state``."""
        x, normal, dis = state
        B, P, n = sets.shape
        idx = sets.reshape(B, P * n)

        def pick(a):
            return torch.gather(a, 1, idx[..., None].expand(B, P * n, 3)).reshape(B, P, n, 3)

        d = torch.gather(dis, 1, idx).reshape(B, P, n)
        return force_closure(pick(x), pick(normal)) + self.weights["dis"] * d.sum(-1)

    def terms(self, pose: torch.Tensor, contacts: torch.Tensor) -> dict[str, torch.Tensor]:
        """Each energy (B,) of poses (B, 31) with contact candidate indices (B, n)."""
        return self.terms_at(self.hand.link_frames(pose), pose, contacts)

    def terms_at(self, frames, pose: torch.Tensor, contacts: torch.Tensor) -> dict[str, torch.Tensor]:
        """``terms`` for link frames already computed from ``pose``."""
        pen = e_pen_spheres(self.sdf, sphere_centres(frames, self.spheres), self.spheres.pen_radius)
        return {
            **self.contact_terms(frames, contacts),
            "E_pen": pen,
            "E_spen": self_penetration(sphere_centres(frames, self.keypoints), self.keypoints),
            "E_joints": joint_violation(self.hand, pose[:, JOINTS]),
        }

    def total(self, terms: dict[str, torch.Tensor]) -> torch.Tensor:
        w = self.weights
        return (terms["E_fc"] + w["dis"] * terms["E_dis"] + w["pen"] * terms["E_pen"]
                + w["spen"] * terms["E_spen"] + terms["E_joints"])


def measure(energy: SeedEnergy, collision: HandCollision, object_points: torch.Tensor,
            pose: torch.Tensor, contacts: torch.Tensor, chunk: int = 64) -> dict[str, torch.Tensor]:
    """The keep-filter measures (B,) of final poses, no grad: E_fc, E_dis, E_spen, E_joints as in
    the search, E_pen as DexGraspNet measures it (sum of depths of ``object_points`` (M, 3), or each
    row's own (B, M, 3), inside the collision primitives, ``terms.e_pen_capsules``), and ``pen_visual``,
    the largest depth of a hand surface point (visual meshes) inside the object (winding-number sign)."""
    out = []
    with torch.no_grad():
        for a in range(0, len(pose), chunk):
            p, c, e = pose[a:a + chunk], contacts[a:a + chunk], energy.rows(a, a + chunk)
            t = e.terms(p, c)
            T = e.hand.link_transforms(p)
            y = object_points[a:a + chunk] if object_points.ndim == 3 else object_points.expand(len(p), -1, -1)
            t["E_pen"] = e_pen_capsules(collision, y, T)
            t["pen_visual"] = (-e.sdf(e.hand.surface_points(p))).clamp_min(0).amax(-1)
            out.append(t)
    return {k: torch.cat([o[k] for o in out]) for k in out[0]}

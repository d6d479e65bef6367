"""The ShadowHand (OpenAI's ``robot0`` hand, as in DexGraspNet): kinematics, surface, mirroring.

The hand is read at run time from the installed ``gymnasium-robotics`` package (its MJCF
``envs/assets/hand/reach.xml``, which includes ``shared.xml``, ``shared_asset.xml`` and
``robot.xml`` and sets ``<compiler angle="radian" meshdir="../stls/hand">``) without
importing that package. The root is the ``robot0:palm`` body frame, the same root as
DexGraspNet's ``grasp_generation/mjcf/shadow_hand_wrist_free.xml`` (palm body directly under
the world, identity frame); forearm, wrist and the wrist joints WRJ1/WRJ0 are not part of it.

Pose (B, 31) = [t (3), rot6d (6) = first two columns of R, joint angles (22) in JOINT_NAMES
order]; the palm frame in the world (object) frame is x_world = R x_palm + t.

Left hand: the exact mirror of the right through the palm frame's y = 0 plane,
M = diag(1, -1, 1), with the same joint names, limits and angle values. Link-local geometry is
reflected (u = M v, faces reversed so that winding stays outward) and link frames in the palm
frame are [M R_k M, M t_k] where [R_k, t_k] is the right hand's; every transform returned is a
proper rotation. A left-hand point is therefore R_L M f(theta, v) + t_L where f is the right
hand's palm-frame kinematics. ``mirror_pose`` turns a right grasp into the left grasp reflected
through a plane (and back).

Parts (``HandPart``): the links of each finger (knuckle, proximal, middle, distal) belong to that
finger; the thumb's thproximal, thmiddle, thdistal to the thumb; the palm and the little
finger's metacarpal (``robot0:lfmetacarpal``, which forms the ulnar edge of the palm) to PALM.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import os
from enum import IntEnum
from typing import Mapping

import numpy as np
import torch

from ._mjcf import MJCFModel, load_mjcf, mat_to_quat, quat_to_mat
from .rotation import (
    euler_sxyz_to_matrix,
    matrix_to_euler_sxyz,
    matrix_to_rot6d,
    rot6d_to_matrix,
)

__all__ = [
    "ShadowHand",
    "JOINT_NAMES",
    "WRIST_TRANSLATION_NAMES",
    "WRIST_ROTATION_NAMES",
    "HandPart",
    "FINGERTIP_LINKS",
    "MIRROR_M",
    "POSE_DIM",
    "mirror_pose",
    "reflection_matrix",
    "hand_asset_dir",
]

_PREFIX = "robot0:"

JOINT_NAMES: tuple[str, ...] = tuple(
    _PREFIX + n
    for n in (
        "FFJ3", "FFJ2", "FFJ1", "FFJ0",
        "MFJ3", "MFJ2", "MFJ1", "MFJ0",
        "RFJ3", "RFJ2", "RFJ1", "RFJ0",
        "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
        "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
    )
)
WRIST_TRANSLATION_NAMES: tuple[str, ...] = ("WRJTx", "WRJTy", "WRJTz")
WRIST_ROTATION_NAMES: tuple[str, ...] = ("WRJRx", "WRJRy", "WRJRz")
POSE_DIM = 3 + 6 + len(JOINT_NAMES)  # 31

ROOT_BODY = _PREFIX + "palm"
VISUAL_CLASS = _PREFIX + "D_Vizual"
COLLISION_CLASS = _PREFIX + "DC_Hand"

MIRROR_M = np.diag([1.0, -1.0, 1.0])  # the hand-local reflection that makes a left hand


class HandPart(IntEnum):
    THUMB = 0
    INDEX = 1  # ff
    MIDDLE = 2  # mf
    RING = 3  # rf
    LITTLE = 4  # lf
    PALM = 5


def _part_of(link: str) -> HandPart:
    n = link[len(_PREFIX):] if link.startswith(_PREFIX) else link
    if n in ("palm", "lfmetacarpal"):
        return HandPart.PALM
    for key, part in (("th", HandPart.THUMB), ("ff", HandPart.INDEX), ("mf", HandPart.MIDDLE),
                      ("rf", HandPart.RING), ("lf", HandPart.LITTLE)):
        if n.startswith(key):
            return part
    raise ValueError(f"no hand part for link {link!r}")


FINGERTIP_LINKS: tuple[str, ...] = tuple(
    _PREFIX + n for n in ("ffdistal", "mfdistal", "rfdistal", "lfdistal", "thdistal")
)


def hand_asset_dir() -> str:
    """``.../gymnasium_robotics/envs/assets`` of the installed package (not imported)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            "gymnasium-robotics is not installed; it ships the robot0 ShadowHand MJCF and meshes "
            "(pip install gymnasium-robotics)"
        )
    return os.path.join(list(spec.submodule_search_locations)[0], "envs", "assets")


def robot0_xml() -> str:
    """Path of gymnasium-robotics' ``hand/reach.xml``, the model file of the robot0 ShadowHand."""
    return os.path.join(hand_asset_dir(), "hand", "reach.xml")


@functools.lru_cache(maxsize=1)
def kinematic_tree() -> MJCFModel:
    """The right hand's bodies, joints and geoms from the palm down (parsed ``robot0_xml()``,
    bodies in depth-first order, parents before children), as plain structs of arrays."""
    return load_mjcf(robot0_xml()).subtree(ROOT_BODY)


@functools.lru_cache(maxsize=None)
def _load_mesh(file: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.load(file, force="mesh")  # process=True merges the STL's duplicate vertices
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def reflection_matrix(normal, dtype=None, device=None) -> torch.Tensor:
    """S = I - 2 n n^T for a (..., 3) normal (normalised here)."""
    n = torch.as_tensor(normal, dtype=dtype, device=device)
    n = n / n.norm(dim=-1, keepdim=True)
    eye = torch.eye(3, dtype=n.dtype, device=n.device)
    return eye - 2.0 * n[..., :, None] * n[..., None, :]


def mirror_pose(pose: torch.Tensor, normal, center=None) -> torch.Tensor:
    """Mirror a hand pose through the plane {x : n.(x - c) = 0} and switch sides.

    pose (..., 31) of a right (or left) hand -> pose of the other side:
    R' = S R M, t' = S (t - c) + c, theta' = theta, with S = I - 2 n n^T, M = diag(1, -1, 1).
    Applied to the raw 6D columns (a1, a2) -> (S a1, -S a2), which is exact for any 6D input
    (Gram-Schmidt commutes with S) and makes mirroring twice the identity.
    ``normal`` and ``center`` are (3,) or (..., 3); ``center`` defaults to the origin.
    """
    if pose.shape[-1] != POSE_DIM:
        raise ValueError(f"mirror_pose expects (..., {POSE_DIM}), got {tuple(pose.shape)}")
    S = reflection_matrix(normal, dtype=pose.dtype, device=pose.device)
    t = pose[..., 0:3]
    a1 = pose[..., 3:6]
    a2 = pose[..., 6:9]
    if center is None:
        t2 = (S @ t[..., None])[..., 0]
    else:
        c = torch.as_tensor(center, dtype=pose.dtype, device=pose.device)
        t2 = (S @ (t - c)[..., None])[..., 0] + c
    b1 = (S @ a1[..., None])[..., 0]
    b2 = -(S @ a2[..., None])[..., 0]
    return torch.cat((t2, b1, b2, pose[..., 9:]), dim=-1)


class ShadowHand:
    """Batched, differentiable (torch autograd) ShadowHand model; see the module docstring."""

    def __init__(
        self,
        side: str = "right",
        device="cpu",
        n_surface_points: int = 2048,
        seed: int = 0,
        dtype: torch.dtype = torch.float32,
    ):
        if side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {side!r}")
        self.side = side
        self.device = torch.device(device)
        self.dtype = dtype
        self.joint_names = list(JOINT_NAMES)
        model = kinematic_tree()
        mirror = side == "left"
        Mx = MIRROR_M

        # ---- kinematic tree (all bodies under the palm, placeholders included) ----
        bodies = model.bodies
        self._body_names = [b.name for b in bodies]
        self._parent = [b.parent for b in bodies]
        jindex = {n: i for i, n in enumerate(JOINT_NAMES)}
        lower = np.zeros(len(JOINT_NAMES))
        upper = np.zeros(len(JOINT_NAMES))
        seen = set()
        rot0, pos0, axes, jpos, jidx, jref, jslide = [], [], [], [], [], [], []
        for b in bodies:
            rot0.append(quat_to_mat(b.quat))
            pos0.append(b.pos)
            if len(b.joints) > 1:
                raise NotImplementedError(f"body {b.name} has several joints")
            if b.joints:
                j = b.joints[0]
                if j.name not in jindex:
                    raise ValueError(f"unexpected joint {j.name} in the hand MJCF")
                seen.add(j.name)
                k = jindex[j.name]
                lower[k], upper[k] = j.range
                axes.append(j.axis)
                jpos.append(j.pos)
                jidx.append(k)
                jref.append(j.ref)
                jslide.append(j.type == "slide")
            else:
                axes.append(np.array([0.0, 0.0, 1.0]))
                jpos.append(np.zeros(3))
                jidx.append(-1)
                jref.append(0.0)
                jslide.append(False)
        missing = [n for n in JOINT_NAMES if n not in seen]
        if missing:
            raise ValueError(f"hand MJCF lacks joints {missing}")
        f = dict(dtype=dtype, device=self.device)
        nb = len(bodies)
        ax = np.stack(axes)
        K = np.zeros((nb, 3, 3))
        K[:, 0, 1], K[:, 0, 2] = -ax[:, 2], ax[:, 1]
        K[:, 1, 0], K[:, 1, 2] = ax[:, 2], -ax[:, 0]
        K[:, 2, 0], K[:, 2, 1] = -ax[:, 1], ax[:, 0]
        hinge = np.array([j >= 0 and not sl for j, sl in zip(jidx, jslide)])
        slide = np.array([j >= 0 and sl for j, sl in zip(jidx, jslide)])
        K[~hinge] = 0.0  # jointless bodies: R_joint = I
        # bodies sorted by depth; each level's parents come from earlier levels
        depth = []
        for b in bodies:
            depth.append(0 if b.parent < 0 else depth[b.parent] + 1)
        if depth.count(0) != 1 or depth[0] != 0:
            raise RuntimeError("the hand tree must have a single root (the palm)")
        order = sorted(range(nb), key=lambda k: (depth[k], k))
        where = {k: i for i, k in enumerate(order)}
        self._levels = []
        for d in range(1, max(depth) + 1):
            ks = [k for k in order if depth[k] == d]
            self._levels.append((torch.tensor(ks, dtype=torch.long, device=self.device),
                                 torch.tensor([where[bodies[k].parent] for k in ks], dtype=torch.long,
                                              device=self.device)))
        self._body_pos_in_order = where
        self._jidx = torch.tensor([max(j, 0) for j in jidx], dtype=torch.long, device=self.device)
        self._jmask = torch.tensor([float(j >= 0) for j in jidx], **f)
        self._hinge = torch.tensor(hinge.astype(np.float64), **f)
        self._slide = torch.tensor(slide.astype(np.float64), **f)
        self._any_slide = bool(slide.any())
        self._rot0 = torch.tensor(np.stack(rot0), **f)
        self._pos0 = torch.tensor(np.stack(pos0), **f)
        self._axis = torch.tensor(ax, **f)
        self._K = torch.tensor(K, **f)
        self._K2 = torch.tensor(K @ K, **f)
        self._jpos = torch.tensor(np.stack(jpos), **f)
        self._any_jpos = bool(np.any(np.stack(jpos)[hinge] != 0)) if hinge.any() else False
        self._jref = torch.tensor(np.array(jref), **f)
        self.joint_lower = torch.tensor(lower, **f)
        self.joint_upper = torch.tensor(upper, **f)

        # ---- links: bodies with visual mesh geometry, palm first (file order) ----
        self.link_names: list[str] = []
        self._link_body: list[int] = []
        self.link_meshes: list[tuple[np.ndarray, np.ndarray]] = []
        self.collision_geoms: list[list[dict]] = []
        for bi, b in enumerate(bodies):
            vis = [g for g in b.geoms if g.cls == VISUAL_CLASS and g.type == "mesh"]
            if not vis:
                continue
            verts, faces, off = [], [], 0
            for g in vis:
                mesh = model.meshes[g.mesh]
                v, fc = _load_mesh(mesh.file)
                v = (v * mesh.scale) @ quat_to_mat(g.quat).T + g.pos
                verts.append(v)
                faces.append(fc + off)
                off += len(v)
            V = np.concatenate(verts)
            F = np.concatenate(faces)
            if mirror:
                V = V @ Mx.T
                F = F[:, ::-1].copy()
            self.link_names.append(b.name)
            self._link_body.append(bi)
            self.link_meshes.append((V, F))
            cols = []
            for g in b.geoms:
                if g.cls != COLLISION_CLASS:
                    continue
                if g.type not in ("capsule", "box"):
                    raise NotImplementedError(f"collision geom type {g.type} ({g.name})")
                pos = np.asarray(g.pos, dtype=np.float64)
                quat = np.asarray(g.quat, dtype=np.float64) / np.linalg.norm(g.quat)
                if mirror:
                    pos = Mx @ pos
                    quat = mat_to_quat(Mx @ quat_to_mat(quat) @ Mx)
                cols.append({"name": g.name, "type": g.type, "pos": pos, "quat": quat,
                             "size": np.asarray(g.size, dtype=np.float64).copy()})
            self.collision_geoms.append(cols)
        if self.link_names[0] != ROOT_BODY:
            raise RuntimeError("palm must be the first link")
        L = len(self.link_names)
        self.link_parts = [int(_part_of(n)) for n in self.link_names]
        self._link_body_t = torch.tensor([self._body_pos_in_order[b] for b in self._link_body], dtype=torch.long,
                                         device=self.device)  # link -> row of the depth-ordered FK

        # ---- whole-hand mesh (link frames), vertex -> link ----
        vl, fl, off = [], [], 0
        self._vertex_slices = []
        for li, (V, F) in enumerate(self.link_meshes):
            vl.append(V)
            fl.append(F + off)
            self._vertex_slices.append((off, off + len(V)))
            off += len(V)
        self._mesh_local = torch.tensor(np.concatenate(vl), **f)
        self.faces = torch.tensor(np.concatenate(fl), dtype=torch.long, device=self.device)
        self.vertex_link = torch.tensor(
            np.concatenate([np.full(len(V), i) for i, (V, _) in enumerate(self.link_meshes)]),
            dtype=torch.long, device=self.device,
        )

        # ---- surface points: sampled once, area-weighted, seeded, on the RIGHT meshes, then
        # reflected for the left hand so both sides share the same points (index by index) ----
        self.n_surface_points = int(n_surface_points)
        pts, nrm, plink = self._sample_surface(self.n_surface_points, seed, mirror)
        self.local_points = torch.tensor(pts, **f)
        self.local_normals = torch.tensor(nrm, **f)
        self.point_link = torch.tensor(plink, dtype=torch.long, device=self.device)
        self.point_part = torch.tensor(np.asarray(self.link_parts, dtype=np.int64)[plink],
                                       dtype=torch.long, device=self.device)
        tips = np.array([n in FINGERTIP_LINKS for n in self.link_names])
        self.fingertip_mask = torch.tensor(tips[plink], dtype=torch.bool, device=self.device)
        counts = np.bincount(plink, minlength=L)
        ends = np.cumsum(counts)
        self._point_slices = [(int(e - c), int(e)) for c, e in zip(counts, ends)]

    # ------------------------------------------------------------------------------------------
    def _sample_surface(self, n: int, seed: int, mirror: bool):
        rng = np.random.default_rng(seed)
        tris, links = [], []
        for li, (V, F) in enumerate(self.link_meshes):
            if mirror:  # undo the reflection: sample the right hand, reflect the samples
                V = V @ MIRROR_M.T
                F = F[:, ::-1]
            tris.append(V[F])
            links.append(np.full(len(F), li))
        tris = np.concatenate(tris)  # (F, 3, 3)
        links = np.concatenate(links)
        cr = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        fi = rng.choice(len(tris), size=n, p=area / area.sum())
        r1 = np.sqrt(rng.random(n))
        r2 = rng.random(n)
        w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
        pts = np.einsum("nk,nkj->nj", w, tris[fi])
        nrm = cr[fi] / np.maximum(np.linalg.norm(cr[fi], axis=1, keepdims=True), 1e-30)
        plink = links[fi]
        order = np.argsort(plink, kind="stable")
        pts, nrm, plink = pts[order], nrm[order], plink[order]
        if mirror:
            pts = pts @ MIRROR_M.T
            nrm = nrm @ MIRROR_M.T
        return pts, nrm, plink.astype(np.int64)

    @property
    def n_links(self) -> int:
        return len(self.link_names)

    # ------------------------------------------------------------------------------------------
    # kinematics
    def _check_pose(self, pose: torch.Tensor) -> torch.Tensor:
        if not torch.is_tensor(pose):
            pose = torch.as_tensor(pose, dtype=self.dtype, device=self.device)
        if pose.shape[-1] != POSE_DIM:
            raise ValueError(f"pose must be (..., {POSE_DIM}), got {tuple(pose.shape)}")
        return pose

    def _palm_frame_fk(self, theta: torch.Tensor):
        """theta (B, 22) -> rotations (B, nbodies, 3, 3), positions (B, nbodies, 3) of every body
        of the right hand in the palm frame, rows in depth order (one batched step per level)."""
        B = theta.shape[0]
        dt = theta.dtype
        c = lambda x: x.to(dt)  # noqa: E731  (constants follow the pose's dtype)
        q = theta[:, self._jidx] * c(self._jmask) - c(self._jref) * c(self._jmask)  # (B, nb)
        qh = q * c(self._hinge)
        s_ = torch.sin(qh)[..., None, None]
        c_ = (1.0 - torch.cos(qh))[..., None, None]
        Rj = torch.eye(3, dtype=dt, device=theta.device) + s_ * c(self._K) + c_ * c(self._K2)  # (B, nb, 3, 3)
        rot0 = c(self._rot0)
        A = rot0 @ Rj  # body frame relative to its parent
        b = c(self._pos0).expand(B, -1, -1)
        if self._any_jpos:  # hinge about an axis through jpos: p += R0 (a - Rj a)
            a = c(self._jpos)
            b = b + (rot0 @ (a[..., None] - Rj @ a[..., None]))[..., 0]
        if self._any_slide:
            b = b + (rot0 @ c(self._axis)[..., None])[..., 0] * (q * c(self._slide))[..., None]
        Rs = [torch.eye(3, dtype=dt, device=theta.device).expand(B, 1, 3, 3)]
        ps = [torch.zeros(B, 1, 3, dtype=dt, device=theta.device)]
        for ks, parents in self._levels:
            Rcat = torch.cat(Rs, 1) if len(Rs) > 1 else Rs[0]
            pcat = torch.cat(ps, 1) if len(ps) > 1 else ps[0]
            Rp = Rcat[:, parents]
            Rs.append(Rp @ A[:, ks])
            ps.append(pcat[:, parents] + (Rp @ b[:, ks, :, None])[..., 0])
        return torch.cat(Rs, 1), torch.cat(ps, 1)

    def link_frames(self, pose: torch.Tensor):
        """pose (..., 31) -> (R (..., L, 3, 3), t (..., L, 3)): each link's body frame in the world."""
        pose = self._check_pose(pose)
        lead = pose.shape[:-1]
        pose = pose.reshape(-1, POSE_DIM)
        Rroot = rot6d_to_matrix(pose[:, 3:9])
        troot = pose[:, 0:3]
        R, p = self._palm_frame_fk(pose[:, 9:])
        R = R[:, self._link_body_t]
        p = p[:, self._link_body_t]
        if self.side == "left":
            m = torch.tensor([1.0, -1.0, 1.0], dtype=pose.dtype, device=pose.device)
            R = R * m[:, None] * m[None, :]  # M R M
            p = p * m  # M p
        Rw = Rroot[:, None] @ R
        pw = (Rroot[:, None] @ p[..., None])[..., 0] + troot[:, None]
        L = Rw.shape[1]
        return Rw.reshape(*lead, L, 3, 3), pw.reshape(*lead, L, 3)

    def link_transforms(self, pose: torch.Tensor) -> torch.Tensor:
        """pose (..., 31) -> (..., L, 4, 4) world transform of each link's body frame."""
        R, p = self.link_frames(pose)
        top = torch.cat((R, p[..., None]), dim=-1)
        bottom = torch.zeros(*top.shape[:-2], 1, 4, dtype=top.dtype, device=top.device)
        bottom[..., 0, 3] = 1.0
        return torch.cat((top, bottom), dim=-2)

    def _transform_grouped(self, R, p, local, slices):
        out = []
        for li, (a, b) in enumerate(slices):
            if b == a:
                continue
            out.append(local[a:b].to(R.dtype) @ R[..., li, :, :].transpose(-1, -2) + p[..., li, None, :])
        return torch.cat(out, dim=-2)

    def surface_points(self, pose: torch.Tensor) -> torch.Tensor:
        """pose (..., 31) -> (..., N, 3) world positions of the sampled surface points."""
        R, p = self.link_frames(pose)
        return self._transform_grouped(R, p, self.local_points, self._point_slices)

    def surface_normals(self, pose: torch.Tensor) -> torch.Tensor:
        """pose (..., 31) -> (..., N, 3) world outward normals at the surface points."""
        R, _ = self.link_frames(pose)
        zero = torch.zeros(R.shape[:-1], dtype=R.dtype, device=R.device)
        return self._transform_grouped(R, zero, self.local_normals, self._point_slices)

    def mesh(self, pose: torch.Tensor):
        """pose (..., 31) -> (verts (..., V, 3), faces (F, 3) int64) of all link meshes."""
        R, p = self.link_frames(pose)
        return self._transform_grouped(R, p, self._mesh_local, self._vertex_slices), self.faces

    # ------------------------------------------------------------------------------------------
    # DexGraspNet qpos dicts
    def pose_from_qpos(self, qpos_dicts) -> torch.Tensor:
        """DexGraspNet qpos dicts (a list, or one dict) -> (B, 31) pose.

        Keys: the 22 joint names (with or without "robot0:"), WRJTx/y/z (palm position in the
        object frame) and WRJRx/y/z (static 'sxyz' Euler angles of the palm rotation).
        A missing key or a non-finite value raises ValueError naming it.
        """
        if isinstance(qpos_dicts, Mapping):
            qpos_dicts = [qpos_dicts]
        rows = []
        for i, d in enumerate(qpos_dicts):
            if not isinstance(d, Mapping):
                raise ValueError(f"qpos entry {i} is not a dict (got {type(d).__name__})")
            if "qpos" in d and isinstance(d["qpos"], Mapping):
                d = d["qpos"]  # a DexGraspNet record {'qpos': ..., 'scale': ...}
            row = []
            for name in WRIST_TRANSLATION_NAMES + WRIST_ROTATION_NAMES + JOINT_NAMES:
                row.append(_qpos_value(d, name, i))
            rows.append(row)
        if not rows:
            return torch.zeros(0, POSE_DIM, dtype=self.dtype, device=self.device)
        a = torch.tensor(rows, dtype=torch.float64)
        R = euler_sxyz_to_matrix(a[:, 3:6])
        pose = torch.cat((a[:, 0:3], matrix_to_rot6d(R), a[:, 6:]), dim=1)
        return pose.to(dtype=self.dtype, device=self.device)

    def qpos_from_pose(self, pose: torch.Tensor) -> list[dict]:
        """(B, 31) pose -> DexGraspNet qpos dicts (keys as DexGraspNet writes them)."""
        pose = self._check_pose(pose).detach().to("cpu", torch.float64).reshape(-1, POSE_DIM)
        euler = matrix_to_euler_sxyz(rot6d_to_matrix(pose[:, 3:9]))
        out = []
        for b in range(pose.shape[0]):
            d = {n: float(v) for n, v in zip(JOINT_NAMES, pose[b, 9:].tolist())}
            d.update({n: float(v) for n, v in zip(WRIST_ROTATION_NAMES, euler[b].tolist())})
            d.update({n: float(v) for n, v in zip(WRIST_TRANSLATION_NAMES, pose[b, 0:3].tolist())})
            out.append(d)
        return out

    # ------------------------------------------------------------------------------------------
    def canonical_pose(self, batch: int = 1) -> torch.Tensor:
        """Identity palm at the origin, every joint at 0 (clamped into its range): a flat open
        hand, (batch, 31)."""
        pose = torch.zeros(batch, POSE_DIM, dtype=self.dtype, device=self.device)
        pose[:, 3] = 1.0
        pose[:, 7] = 1.0
        pose[:, 9:] = torch.clamp(torch.zeros_like(self.joint_lower), self.joint_lower, self.joint_upper)
        return pose

    def clamp_joints(self, pose: torch.Tensor) -> torch.Tensor:
        """The pose with its joint angles clamped to the limits (differentiable where inside)."""
        th = torch.maximum(torch.minimum(pose[..., 9:], self.joint_upper.to(pose)), self.joint_lower.to(pose))
        return torch.cat((pose[..., :9], th), dim=-1)

    def __repr__(self) -> str:
        return (f"ShadowHand(side={self.side!r}, device={str(self.device)!r}, links={self.n_links}, "
                f"points={self.n_surface_points}, verts={self._mesh_local.shape[0]}, "
                f"faces={self.faces.shape[0]})")


def _qpos_value(d: Mapping, name: str, i: int) -> float:
    if name in d:
        key = name
    elif name.startswith(_PREFIX) and name[len(_PREFIX):] in d:
        key = name[len(_PREFIX):]
    else:
        raise ValueError(f"qpos dict {i}: missing key {name!r}")
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise ValueError(f"qpos dict {i}: key {key!r} is not a number ({d[key]!r})") from None
    if not math.isfinite(v):
        raise ValueError(f"qpos dict {i}: key {key!r} is not finite ({v})")
    return v

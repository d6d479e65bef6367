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

import math
from typing import Mapping

import numpy as np
import torch

from ._hand_assets import (
    FINGERTIP_LINKS,
    JOINT_NAMES,
    MIRROR_M,
    PREFIX as _PREFIX,
    WRIST_ROTATION_NAMES,
    WRIST_TRANSLATION_NAMES,
    HandPart,
    hand_asset_dir,
    joint_tables,
    kinematic_tree,
    link_geometry,
    part_of as _part_of,
    robot0_xml,
)
from .dense_points import surface_grid
from .pose import JOINTS, PALM, POSE_DIM, ROT6D, TRANSLATION, split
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
    "kinematic_tree",
    "robot0_xml",
]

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
    t, rot6d, joints = split(pose)
    a1, a2 = rot6d[..., 0:3], rot6d[..., 3:6]
    if center is None:
        t2 = (S @ t[..., None])[..., 0]
    else:
        c = torch.as_tensor(center, dtype=pose.dtype, device=pose.device)
        t2 = (S @ (t - c)[..., None])[..., 0] + c
    b1 = (S @ a1[..., None])[..., 0]
    b2 = -(S @ a2[..., None])[..., 0]
    return torch.cat((t2, b1, b2, joints), dim=-1)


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
        # the mirror's diagonal on the device once (made from numpy at each call it would be a host copy, a sync)
        self._mirror_diag = torch.tensor(MIRROR_M.diagonal().copy(), dtype=torch.float64, device=self.device)

        # ---- kinematic tree (all bodies under the palm, placeholders included) ----
        t = joint_tables(model)
        f = dict(dtype=dtype, device=self.device)
        K = np.zeros((len(t.axis), 3, 3))  # cross-product matrices of the hinge axes
        K[:, 0, 1], K[:, 0, 2] = -t.axis[:, 2], t.axis[:, 1]
        K[:, 1, 0], K[:, 1, 2] = t.axis[:, 2], -t.axis[:, 0]
        K[:, 2, 0], K[:, 2, 1] = -t.axis[:, 1], t.axis[:, 0]
        K[~t.hinge] = 0.0  # jointless bodies: R_joint = I
        long = dict(dtype=torch.long, device=self.device)
        self._levels = [(torch.tensor(ks, **long), torch.tensor(parents, **long)) for ks, parents in t.levels]
        self._jidx = torch.tensor(np.maximum(t.jidx, 0), **long)
        self._jmask = torch.tensor((t.jidx >= 0).astype(np.float64), **f)
        self._hinge = torch.tensor(t.hinge.astype(np.float64), **f)
        self._slide = torch.tensor(t.slide.astype(np.float64), **f)
        self._any_slide = bool(t.slide.any())
        self._rot0 = torch.tensor(t.rot0, **f)
        self._pos0 = torch.tensor(t.pos0, **f)
        self._axis = torch.tensor(t.axis, **f)
        self._K = torch.tensor(K, **f)
        self._K2 = torch.tensor(K @ K, **f)
        self._jpos = torch.tensor(t.jpos, **f)
        self._any_jpos = bool(np.any(t.jpos[t.hinge] != 0))
        self._jref = torch.tensor(t.jref, **f)
        self.joint_lower = torch.tensor(t.lower, **f)
        self.joint_upper = torch.tensor(t.upper, **f)

        # ---- links: bodies with visual mesh geometry, palm first (file order) ----
        links = link_geometry(model, mirror)
        self.link_names, self.link_meshes, self.collision_geoms = links.names, links.meshes, links.collision_geoms
        L = len(self.link_names)
        self.link_parts = [int(_part_of(n)) for n in self.link_names]
        self._link_body_t = torch.tensor([t.row[b] for b in links.body], **long)  # link -> row of the FK
        # the Warp kinematics of float32 poses (link_transforms), built per device when first used
        self._fk_spec = (t, np.array([t.row[b] for b in links.body]), MIRROR_M.diagonal().copy() if mirror else None)
        self._fk = {}
        self._body_row_t = torch.tensor([t.row[b] for b in range(len(model.bodies))], **long)  # body -> row
        # point_jacobians, in the FK's rows (palm, then each level's bodies): each row's body, which rows' hinges
        # move each link (its chain from the palm), and each row's joint
        row_body = np.concatenate([[0]] + [np.asarray(ks) for ks, _ in t.levels])
        parent = np.full(len(row_body), -1)
        for ks, parents in t.levels:
            parent[[t.row[int(k)] for k in ks]] = parents
        moves = t.hinge[row_body] & (t.jidx[row_body] >= 0)
        chains = np.zeros((L, len(row_body)))
        for li, b in enumerate(links.body):
            r = t.row[b]
            while r >= 0:
                chains[li, r] = float(moves[r])
                r = parent[r]
        self._chains = torch.tensor(chains, **f)
        self._row_body = torch.tensor(row_body, **long)
        joint_of_row = np.zeros((len(row_body), len(JOINT_NAMES)))
        joint_of_row[np.flatnonzero(moves), t.jidx[row_body][moves]] = 1.0
        self._joint_of_row = torch.tensor(joint_of_row, **f)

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
        # the same points as indices: gathering by index needs no host sync (a mask's count does)
        self.fingertip_index = torch.tensor(np.flatnonzero(tips[plink]), dtype=torch.long, device=self.device)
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

    def dense_surface_points(self, spacing: float = 5.0e-4, face_spacing: float = 2.0e-3) -> tuple[np.ndarray, np.ndarray]:
        """Dense points of every link's visual mesh in its own frame, for the full-geometry acceptance
        test: (points (N, 3) float32, link (N,) int32). Every vertex, edge samples at most ``spacing``
        (m) apart and face grids of step ``face_spacing`` (:func:`dhagrasp_warp.dense_points.surface_grid`,
        which says why the faces may be coarser); built once per spacing."""
        cache = self.__dict__.setdefault("_dense_cache", {})
        if (spacing, face_spacing) not in cache:
            pts = [surface_grid(V, F, spacing, face_spacing=face_spacing) for V, F in self.link_meshes]
            cache[spacing, face_spacing] = (np.concatenate(pts).astype(np.float32),
                              np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(pts)]))
        return cache[spacing, face_spacing]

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
        return self._world_frames(pose, self._link_body_t)

    def body_frames(self, pose: torch.Tensor):
        """pose (..., 31) -> (R (..., B, 3, 3), t (..., B, 3)): the world frame of every body of the
        kinematic tree (``kinematic_tree().bodies`` order: the palm, the links and the mesh-less
        ``thbase`` / ``thhub``)."""
        return self._world_frames(pose, self._body_row_t)

    def _world_frames(self, pose: torch.Tensor, rows: torch.Tensor):
        pose = self._check_pose(pose)
        lead = pose.shape[:-1]
        pose = pose.reshape(-1, POSE_DIM)
        Rroot = rot6d_to_matrix(pose[:, ROT6D])
        troot = pose[:, TRANSLATION]
        R, p = self._palm_frame_fk(pose[:, JOINTS])
        R = R[:, rows]
        p = p[:, rows]
        if self.side == "left":
            m = self._mirror_diag.to(device=pose.device, dtype=pose.dtype)
            R = R * m[:, None] * m[None, :]  # M R M
            p = p * m  # M p
        Rw = Rroot[:, None] @ R
        pw = (Rroot[:, None] @ p[..., None])[..., 0] + troot[:, None]
        L = Rw.shape[1]
        return Rw.reshape(*lead, L, 3, 3), pw.reshape(*lead, L, 3)

    def point_jacobians(self, pose: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
        """d x / d theta (N, L, 3, 22): how the world point ``point[:, l]`` (N, L, 3), fixed to link l, moves with the
        22 joint angles at ``pose`` (N, 31), wrist fixed, in the pose's dtype. Each hinge b on link l's chain from the
        palm contributes its axis times the lever arm, (R_b a_b) x (y - o_b), with o_b = t_b + R_b jpos_b a point of
        its axis (palm frame, the right hand's tree; the left hand's points are mirrored into it and back)."""
        if self._any_slide:
            raise NotImplementedError("point_jacobians: slide joints")
        pose = self._check_pose(pose).reshape(-1, POSE_DIM)
        dt = pose.dtype
        Rroot = rot6d_to_matrix(pose[:, ROT6D])
        m = self._mirror_diag.to(device=pose.device, dtype=dt) if self.side == "left" else torch.ones(
            3, dtype=dt, device=pose.device)
        y = ((point.to(dt) - pose[:, None, TRANSLATION]) @ Rroot) * m             # palm frame, right-hand tree
        R, p = self._palm_frame_fk(pose[:, JOINTS])                                # (N, nb, 3, 3), (N, nb, 3)
        axis = (R @ self._axis.to(dt)[self._row_body, :, None])[..., 0]            # hinge axes, palm frame
        anchor = p + (R @ self._jpos.to(dt)[self._row_body, :, None])[..., 0]
        chain = self._chains.to(dt)                                                # (L, nb): hinge b moves link l
        lever = torch.linalg.cross(axis[:, None], y[:, :, None] - anchor[:, None], dim=-1) * chain[None, :, :, None]
        J = torch.einsum("nlbc,bj->nlcj", lever, self._joint_of_row.to(dt))        # (N, L, 3, 22)
        return torch.einsum("nic,nlcj->nlij", Rroot * m, J)                        # back to the world: Rroot M

    def link_transforms(self, pose: torch.Tensor) -> torch.Tensor:
        """pose (..., 31) -> (..., L, 4, 4) world transform of each link's body frame. float32 poses go through
        the Warp kinematics (:class:`~dhagrasp_warp.kinematics.HandKinematics`: one thread a pose, so a pose's
        transforms and gradient do not depend on its batch), others through the torch kinematics (``link_frames``)."""
        pose = self._check_pose(pose)
        if pose.dtype == torch.float32:
            if pose.device not in self._fk:
                from .kinematics import HandKinematics

                self._fk[pose.device] = HandKinematics.build(*self._fk_spec, pose.device)
            T = self._fk[pose.device](pose.reshape(-1, POSE_DIM))
            return T.reshape(*pose.shape[:-1], *T.shape[1:])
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
        euler = matrix_to_euler_sxyz(rot6d_to_matrix(pose[:, ROT6D]))
        out = []
        for b in range(pose.shape[0]):
            d = {n: float(v) for n, v in zip(JOINT_NAMES, pose[b, JOINTS].tolist())}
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
        pose[:, JOINTS] = torch.clamp(torch.zeros_like(self.joint_lower), self.joint_lower, self.joint_upper)
        return pose

    def clamp_joints(self, pose: torch.Tensor) -> torch.Tensor:
        """The pose with its joint angles clamped to the limits (differentiable where inside)."""
        th = torch.maximum(torch.minimum(pose[..., JOINTS], self.joint_upper.to(pose)), self.joint_lower.to(pose))
        return torch.cat((pose[..., PALM], th), dim=-1)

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

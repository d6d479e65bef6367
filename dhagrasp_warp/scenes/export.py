"""Export grasps, grids of grasps, SymOpt trajectories and validation motion to OpenUSD.

Every writer validates its inputs first (a bad index, shape, NaN or missing mesh raises a
``ValueError`` subclass naming the input, and nothing is written), builds the stage in memory
and moves it into place atomically. Poses are ``(…, 31)`` palm poses in the object frame
(``dhagrasp_warp.hand``); the object is ``obj.vertices * scale`` (metres). Animated stages have
time codes 0..T-1; the default (non-animated) value of every transform is one chosen frame, the
one physics importers read: the optimised (last) SymOpt step, the first validation step.
"""

from __future__ import annotations

import math
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dhagrasp_warp.store.errors import DatasetError
from dhagrasp_warp.pose import JOINTS
from dhagrasp_warp.store.reader import check_poses

from .options import APPROXIMATIONS, StageOptions

EXTENSIONS = (".usda", ".usd", ".usdc")


class SceneError(ValueError):
    """Input a scene cannot be written from; the message names the input and the fault."""


@dataclass
class GraspCell:
    """One grasp of a scene, in its own grid cell (the object frame, offset in the grid)."""

    name: str
    scale: float
    right: np.ndarray  # (T, 31)
    left: np.ndarray | None = None  # (T, 31)
    object_motion: np.ndarray | None = None  # (T, 4, 4) object body in the grasp frame
    contact: np.ndarray | None = None  # (V,) or (2, V) per object vertex, in [0, 1]
    label: dict | None = None  # written as the cell prim's customData


def _poses(x, what: str, ndim: int) -> np.ndarray:
    """Float64 poses (…, 31) with ``ndim`` dimensions, finite, else SceneError."""
    a = np.asarray(x.detach().cpu().numpy() if hasattr(x, "detach") else x, dtype=np.float64)
    if a.ndim != ndim:
        raise SceneError(f"{what}: expected {ndim} dimensions (…, 31), got shape {a.shape}")
    try:
        check_poses(a.reshape(-1, a.shape[-1]), what)
    except DatasetError as e:
        raise SceneError(str(e)) from None
    return a


def _scales(scale, n: int, default: float, what: str) -> np.ndarray:
    s = np.asarray(default if scale is None else scale, dtype=np.float64)
    s = np.full(n, float(s)) if s.ndim == 0 else s
    if s.shape != (n,) or not (np.isfinite(s) & (s > 0)).all():
        raise SceneError(f"{what}: scale must be one or {n} positive finite values, got {np.asarray(scale)!r}")
    return s


def _contact(contact, n_vertices: int, what: str) -> np.ndarray | None:
    if contact is None:
        return None
    c = np.asarray(contact, dtype=np.float64)
    if c.shape not in ((n_vertices,), (2, n_vertices)):
        raise SceneError(f"{what}: contact map must be (V,) or (2, V) with V = {n_vertices} object "
                         f"vertices, got shape {c.shape}")
    if not (np.isfinite(c).all() and c.min() >= 0.0 and c.max() <= 1.0):
        raise SceneError(f"{what}: contact values must be finite and in [0, 1]")
    return c


def _check_out(out) -> Path:
    out = Path(out)
    if out.suffix not in EXTENSIONS:
        raise SceneError(f"{out}: output must end in one of {EXTENSIONS}")
    if out.is_dir():
        raise SceneError(f"{out}: is a directory")
    return out


def _cells_radius(obj, cells: list, transforms: list, rigs: dict) -> float:
    """Largest distance from a cell's origin reached by its object or hand meshes."""
    reach = {side: np.array([np.linalg.norm(m[0], axis=1).max() if m is not None else 0.0
                             for m in rig.meshes]) for side, rig in rigs.items()}
    r_obj = np.linalg.norm(obj.vertices, axis=1).max()
    radius = 0.0
    for cell, hands in zip(cells, transforms):
        shift = 0.0 if cell.object_motion is None else np.linalg.norm(cell.object_motion[:, :3, 3], axis=1).max()
        radius = max(radius, r_obj * cell.scale + shift)
        for side, T in hands.items():
            radius = max(radius, float((np.linalg.norm(T[..., :3, 3], axis=-1) + reach[side]).max()))
    return radius


def write_cells(out, obj, cells: list[GraspCell], options=None, spacing: float | None = None,
                fps: float = 30.0, default_frame: int = -1, doc: str = "", gravity=None) -> str:
    """Write ``cells`` (validated, same number of frames T where animated) on a square grid;
    ``spacing`` (m) defaults to the cells' size; ``gravity`` (3,) m/s^2 (default -9.81 z).
    Returns the path written."""
    from pxr import Gf, Tf, Usd, UsdGeom

    from . import stage as st
    from .rig import body_transforms, hand_rig

    out = _check_out(out)
    options = options or StageOptions()
    if options.approximation not in APPROXIMATIONS:
        raise SceneError(f"approximation must be one of {APPROXIMATIONS}, got {options.approximation!r}")
    if not (options.friction >= 0 and options.object_density > 0 and options.drive_stiffness >= 0
            and options.drive_damping >= 0):
        raise SceneError(f"friction, drive gains must be >= 0 and density > 0, got {options}")
    names = [c.name for c in cells]
    bad = [n for n in names if not Tf.IsValidIdentifier(n)]
    if bad:
        raise SceneError(f"{out}: {bad[0]!r} is not a valid USD prim name")
    if len(set(names)) != len(names):
        raise SceneError(f"{out}: grasps chosen twice ({sorted(n for n in set(names) if names.count(n) > 1)})")
    frames = {len(c.right) for c in cells} | {len(c.object_motion) for c in cells if c.object_motion is not None}
    frames.discard(1)
    if len(frames) > 1:
        raise SceneError(f"{out}: animated cells have different numbers of frames {sorted(frames)}")
    n_frames = frames.pop() if frames else 1
    default = default_frame % n_frames
    sides = {side: hand_rig(side) for side in ("right", "left")
             if any(getattr(c, side) is not None for c in cells)}
    transforms = [{side: body_transforms(sides[side], getattr(c, side)) for side in sides
                   if getattr(c, side) is not None} for c in cells]
    if spacing is None:
        spacing = 2.2 * _cells_radius(obj, cells, transforms, sides)
    cols = math.ceil(math.sqrt(len(cells)))

    stage = Usd.Stage.CreateInMemory()
    st.init_stage(stage, 0, n_frames - 1, fps, gravity)
    stage.GetRootLayer().documentation = doc
    looks = st.define_looks(stage, options)
    stage.CreateClassPrim("/World/Prototypes")
    UsdGeom.Xform.Define(stage, "/World/Grasps")
    obj_proto = st.define_object_prototype(stage, "/World/Prototypes/object", obj, options.approximation)
    hand_protos = {side: st.define_hand_prototypes(stage, f"/World/Prototypes/{side}_hand", rig)
                   for side, rig in sides.items()}
    still = np.eye(4)[None]
    for i, (cell, hands) in enumerate(zip(cells, transforms)):
        offset = np.eye(4)
        offset[:2, 3] = (i % cols) * spacing, -(i // cols) * spacing
        path = f"/World/Grasps/{cell.name}"
        root = UsdGeom.Xform.Define(stage, path)
        root.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*offset[:3, 3]))
        for key, value in (cell.label or {}).items():
            root.GetPrim().SetCustomDataByKey(key, value)
        group = st.define_hand_group(stage, f"{path}/HandColliders")
        body = st.add_object(stage, f"{path}/Object", obj_proto, cell.scale, looks, options, cell.contact)
        motion = cell.object_motion if cell.object_motion is not None else still
        st.XformWriter(body).set(motion, default % len(motion))
        for side, T in hands.items():
            pose = getattr(cell, side)
            d = default % len(pose)
            bodies = st.add_hand(stage, f"{path}/{side.capitalize()}Hand", sides[side], hand_protos[side],
                                 looks, group, pose[d, JOINTS], offset @ T[d, 0], options)
            for k, b in enumerate(bodies):
                st.XformWriter(b).set(T[:, k], d)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(out.parent / f".{out.stem}.{uuid.uuid4().hex}.tmp{out.suffix}")
    try:
        if not stage.GetRootLayer().Export(tmp):
            raise OSError(f"{out}: USD could not write the stage")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return str(out)


def export_grasps(out, obj, right_pose, left_pose=None, scale=None, contact=None, options=None,
                  spacing: float | None = None, indices=None) -> str:
    """One grasp or a grid of N grasps: ``right_pose`` (N, 31) or (31,), ``left_pose`` likewise
    or None (single-hand grasps), ``scale`` one or N values (default ``obj.scale``),
    ``contact`` per object vertex, (N, V) / (N, 2, V) (right, left), or (V,) / (2, V) for N = 1.
    ``indices`` (N,) name the cells ``grasp_<index>`` (default 0..N-1)."""
    single = np.ndim(right_pose) == 1
    right = _poses(right_pose, "right_pose", 2 - single)
    right = right[None] if single else right
    n = len(right)
    left = None if left_pose is None else _poses(left_pose, "left_pose", 2 - single)
    if left is not None:
        left = left[None] if single else left
        if len(left) != n:
            raise SceneError(f"left_pose has {len(left)} grasps, right_pose {n}")
    scales = _scales(scale, n, obj.scale, "export_grasps")
    if contact is not None:
        contact = np.asarray(contact)[None] if single else np.asarray(contact)
        if contact.ndim not in (2, 3) or len(contact) != n:
            raise SceneError(f"contact must be (N, V) or (N, 2, V) for N = {n} grasps, got shape {contact.shape}")
    indices = np.arange(n) if indices is None else np.asarray(indices)
    if indices.shape != (n,):
        raise SceneError(f"indices must name the {n} grasps, got shape {indices.shape}")
    cells = [GraspCell(name=f"grasp_{int(g):04d}", scale=float(scales[i]), right=right[i:i + 1],
                       left=None if left is None else left[i:i + 1],
                       contact=None if contact is None else _contact(contact[i], len(obj.vertices), f"contact[{i}]"),
                       label={"grasp_index": int(g), "scale": float(scales[i])})
             for i, g in enumerate(indices)]
    return write_cells(out, obj, cells, options, spacing, doc=f"dhagrasp-warp grasps of {obj.code}")


def write_trajectory(out, obj, right_pose, left_pose=None, scale=None, pair_index=None, pairs=None,
                     fps: float = 30.0, options=None, spacing: float | None = None) -> str:
    """A SymOpt optimisation trajectory, animated: ``right_pose`` / ``left_pose`` (T, K, 31)
    (as SymOpt saves ``trajectories/<code>.npz``; left poses in the left hand's convention) or
    (T, 31) for one pair; ``pair_index`` (K,) the grasp each column became (cell names);
    ``pairs`` the columns to write (default all) on a grid; ``scale`` one or K values. Step t
    is time code t; the default value is the last (optimised) step."""
    one = np.ndim(right_pose) == 2
    right = _poses(right_pose, "trajectory right_pose", 3 - one)
    right = right[:, None] if one else right
    T, K = right.shape[:2]
    left = None
    if left_pose is not None:
        left = _poses(left_pose, "trajectory left_pose", 3 - one)
        left = left[:, None] if one else left
        if left.shape[:2] != (T, K):
            raise SceneError(f"trajectory left_pose has (T, K) = {left.shape[:2]}, right_pose {(T, K)}")
    pair_index = np.arange(K) if pair_index is None else np.asarray(pair_index)
    if pair_index.shape != (K,):
        raise SceneError(f"pair_index must have K = {K} entries, got shape {pair_index.shape}")
    pairs = list(range(K)) if pairs is None else [int(k) for k in np.atleast_1d(pairs)]
    bad = [k for k in pairs if not 0 <= k < K]
    if bad or not pairs:
        raise SceneError(f"trajectory pairs {bad or pairs} outside the {K} columns")
    scales = _scales(scale, K, obj.scale, "write_trajectory")
    cells = [GraspCell(name=f"pair_{int(pair_index[k]):04d}", scale=float(scales[k]), right=right[:, k],
                       left=None if left is None else left[:, k],
                       label={"grasp_index": int(pair_index[k]), "column": k, "scale": float(scales[k])})
             for k in pairs]
    return write_cells(out, obj, cells, options, spacing, fps, default_frame=-1,
                       doc=f"dhagrasp-warp SymOpt trajectory ({T} steps) of {obj.code}")


def write_validation(out, obj, right_pose, left_pose, object_positions, object_quats, scale=None,
                     fps: float = 60.0, gravity=None, options=None, name: str = "trial") -> str:
    """One validation trial: the hands hold ``right_pose`` / ``left_pose`` (31,) (left may be
    None) while the object moves: ``object_positions`` (T, 3) and ``object_quats`` (T, 4, w x y z)
    are the object body frame in the grasp (object) frame at each simulation step (step 0 is
    the grasp as posed, usually identity), played at ``fps`` (1 / dt of the recording).
    ``gravity`` (3,) m/s^2 sets the physics scene's gravity (the trial's)."""
    import torch

    from dhagrasp_warp.rotation import quat_to_matrix

    right = _poses(right_pose, "right_pose", 1)[None]
    left = None if left_pose is None else _poses(left_pose, "left_pose", 1)[None]
    pos = np.asarray(object_positions, dtype=np.float64)
    quat = np.asarray(object_quats, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3 or quat.shape != (len(pos), 4) or not len(pos):
        raise SceneError(f"object motion: expected positions (T, 3) and quats (T, 4), "
                         f"got {pos.shape} and {quat.shape}")
    norm = np.linalg.norm(quat, axis=1)
    if not (np.isfinite(pos).all() and np.isfinite(quat).all() and np.allclose(norm, 1.0, atol=1e-3)):
        raise SceneError("object motion: positions and quaternions must be finite, "
                         "quaternions of unit norm (w x y z)")
    motion = np.tile(np.eye(4), (len(pos), 1, 1))
    motion[:, :3, :3] = quat_to_matrix(torch.from_numpy(quat / norm[:, None])).numpy()
    motion[:, :3, 3] = pos
    if gravity is not None:
        gravity = np.asarray(gravity, dtype=np.float64)
        if gravity.shape != (3,) or not np.isfinite(gravity).all() or not gravity.any():
            raise SceneError(f"gravity must be a finite non-zero 3-vector (m/s^2), got {gravity!r}")
    cell = GraspCell(name=name, scale=float(_scales(scale, 1, obj.scale, "write_validation")[0]),
                     right=right, left=left, object_motion=motion)
    return write_cells(out, obj, [cell], options, spacing=0.0, fps=fps, default_frame=0,
                       doc=f"dhagrasp-warp validation trial of {obj.code}", gravity=gravity)


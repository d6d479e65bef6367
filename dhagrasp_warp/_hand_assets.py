"""The ShadowHand's model file and what ShadowHand builds from it: names, joint tables, link geometry.

Plain numpy, read once from the installed ``gymnasium-robotics`` assets (see :mod:`dhagrasp_warp.hand`,
which re-exports the public names).
"""

from __future__ import annotations

import functools
import importlib.util
import os
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .mjcf import MJCFModel, load_mjcf
from .pose import N_JOINTS
from .rotation import mat_to_quat, quat_to_mat

PREFIX = "robot0:"
"""The model file's name prefix of every joint, body and class."""

JOINT_NAMES: tuple[str, ...] = tuple(
    PREFIX + n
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
assert len(JOINT_NAMES) == N_JOINTS, "the pose layout (dhagrasp_warp.pose) names 22 joints"

ROOT_BODY = PREFIX + "palm"
VISUAL_CLASS = PREFIX + "D_Vizual"
COLLISION_CLASS = PREFIX + "DC_Hand"

MIRROR_M = np.diag([1.0, -1.0, 1.0])  # the hand-local reflection that makes a left hand


class HandPart(IntEnum):
    THUMB = 0
    INDEX = 1  # ff
    MIDDLE = 2  # mf
    RING = 3  # rf
    LITTLE = 4  # lf
    PALM = 5


def part_of(link: str) -> HandPart:
    """The hand part (finger or palm) a link belongs to, by its name (with or without :data:`PREFIX`)."""
    n = link[len(PREFIX):] if link.startswith(PREFIX) else link
    if n in ("palm", "lfmetacarpal"):
        return HandPart.PALM
    for key, part in (("th", HandPart.THUMB), ("ff", HandPart.INDEX), ("mf", HandPart.MIDDLE),
                      ("rf", HandPart.RING), ("lf", HandPart.LITTLE)):
        if n.startswith(key):
            return part
    raise ValueError(f"no hand part for link {link!r}")


FINGERTIP_LINKS: tuple[str, ...] = tuple(
    PREFIX + n for n in ("ffdistal", "mfdistal", "rfdistal", "lfdistal", "thdistal")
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


@dataclass(frozen=True)
class JointTables:
    """Per body of the tree (MJCF order): rest frame and joint, and the depth levels of the FK."""

    rot0: np.ndarray  # (nb, 3, 3) body rotation in its parent
    pos0: np.ndarray  # (nb, 3) body position in its parent
    axis: np.ndarray  # (nb, 3) joint axis (z for jointless bodies)
    jpos: np.ndarray  # (nb, 3) joint anchor in the body
    jidx: np.ndarray  # (nb,) index into JOINT_NAMES, -1 for jointless bodies
    jref: np.ndarray  # (nb,) joint reference angle
    hinge: np.ndarray  # (nb,) bool
    slide: np.ndarray  # (nb,) bool
    lower: np.ndarray  # (22,) joint limits, JOINT_NAMES order
    upper: np.ndarray
    levels: list[tuple[list[int], list[int]]]  # per depth >= 1: bodies, their parents' rows in depth order
    row: dict[int, int]  # body -> row of the depth-ordered FK output


def joint_tables(model: MJCFModel) -> JointTables:
    """The kinematic tables of ``model``'s tree (one joint per body at most, all of JOINT_NAMES)."""
    jindex = {n: i for i, n in enumerate(JOINT_NAMES)}
    lower, upper = np.zeros(len(JOINT_NAMES)), np.zeros(len(JOINT_NAMES))
    seen = set()
    rot0, pos0, axes, jpos, jidx, jref, jslide = [], [], [], [], [], [], []
    for b in model.bodies:
        rot0.append(quat_to_mat(b.quat))
        pos0.append(b.pos)
        if len(b.joints) > 1:
            raise NotImplementedError(f"body {b.name} has several joints")
        if not b.joints:
            axes.append(np.array([0.0, 0.0, 1.0]))
            jpos.append(np.zeros(3))
            jidx.append(-1)
            jref.append(0.0)
            jslide.append(False)
            continue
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
    missing = [n for n in JOINT_NAMES if n not in seen]
    if missing:
        raise ValueError(f"hand MJCF lacks joints {missing}")
    jidx, jslide = np.array(jidx), np.array(jslide)
    depth = []  # bodies come parents first
    for b in model.bodies:
        depth.append(0 if b.parent < 0 else depth[b.parent] + 1)
    if depth.count(0) != 1 or depth[0] != 0:
        raise RuntimeError("the hand tree must have a single root (the palm)")
    order = sorted(range(len(depth)), key=lambda k: (depth[k], k))
    row = {k: i for i, k in enumerate(order)}
    levels = []
    for d in range(1, max(depth) + 1):
        ks = [k for k in order if depth[k] == d]
        levels.append((ks, [row[model.bodies[k].parent] for k in ks]))
    return JointTables(np.stack(rot0), np.stack(pos0), np.stack(axes), np.stack(jpos), jidx, np.array(jref),
                       (jidx >= 0) & ~jslide, (jidx >= 0) & jslide, lower, upper, levels, row)


@dataclass(frozen=True)
class LinkGeometry:
    """The bodies with visual meshes (palm first): their link-local meshes and collision primitives."""

    names: list[str]
    body: list[int]  # index into the tree's bodies
    meshes: list[tuple[np.ndarray, np.ndarray]]  # (V, 3) float64, (F, 3) int64 per link
    collision_geoms: list[list[dict]]  # per link: name, type (capsule | box), pos, quat, size


def link_geometry(model: MJCFModel, mirror: bool) -> LinkGeometry:
    """Link meshes and collision geoms of ``model``; ``mirror``: reflected by MIRROR_M, faces reversed."""
    Mx = MIRROR_M
    names, body, meshes, collision = [], [], [], []
    for bi, b in enumerate(model.bodies):
        vis = [g for g in b.geoms if g.cls == VISUAL_CLASS and g.type == "mesh"]
        if not vis:
            continue
        verts, faces, off = [], [], 0
        for g in vis:
            mesh = model.meshes[g.mesh]
            v, fc = _load_mesh(mesh.file)
            verts.append((v * mesh.scale) @ quat_to_mat(g.quat).T + g.pos)
            faces.append(fc + off)
            off += len(v)
        V, F = np.concatenate(verts), np.concatenate(faces)
        if mirror:
            V, F = V @ Mx.T, F[:, ::-1].copy()
        cols = []
        for g in b.geoms:
            if g.cls != COLLISION_CLASS:
                continue
            if g.type not in ("capsule", "box"):
                raise NotImplementedError(f"collision geom type {g.type} ({g.name})")
            pos = np.asarray(g.pos, dtype=np.float64)
            quat = np.asarray(g.quat, dtype=np.float64) / np.linalg.norm(g.quat)
            if mirror:
                pos, quat = Mx @ pos, mat_to_quat(Mx @ quat_to_mat(quat) @ Mx)
            cols.append({"name": g.name, "type": g.type, "pos": pos, "quat": quat,
                         "size": np.asarray(g.size, dtype=np.float64).copy()})
        names.append(b.name)
        body.append(bi)
        meshes.append((V, F))
        collision.append(cols)
    if names[0] != ROOT_BODY:
        raise RuntimeError("palm must be the first link")
    return LinkGeometry(names, body, meshes, collision)

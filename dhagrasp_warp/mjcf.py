"""A small MJCF reader: just what a kinematic tree with mesh and primitive geoms needs.

It resolves ``<include>``, the ``<compiler>`` angle unit / euler sequence / mesh directory,
nested ``<default>`` classes with ``class`` / ``childclass`` inheritance, and body / geom
frames given by ``pos`` with ``quat``, ``axisangle``, ``euler``, ``xyaxes`` or ``zaxis``
(and ``fromto`` for capsules/cylinders). Hinge and slide joints only (free joints are
ignored: the caller picks the root). No MuJoCo import: MuJoCo is the independent check
(tests/test_hand.py).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from .rotation import mat_to_quat, quat_mul, quat_to_mat

__all__ = ["MJJoint", "MJGeom", "MJBody", "MJMesh", "MJCFModel", "load_mjcf"]


def _axisangle_quat(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(axis)
    if n < 1e-12:
        raise ValueError("MJCF: zero rotation axis")
    axis = axis / n
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


# ---------------------------------------------------------------------------------------------
# model records


@dataclass
class MJJoint:
    name: str
    type: str  # "hinge" | "slide"
    axis: np.ndarray  # (3,) unit, in the body frame
    pos: np.ndarray  # (3,) in the body frame
    range: np.ndarray  # (2,) radians (hinge) or metres (slide)
    limited: bool
    ref: float = 0.0


@dataclass
class MJGeom:
    name: str | None
    type: str
    pos: np.ndarray  # (3,) in the body frame
    quat: np.ndarray  # (4,) w x y z, in the body frame
    size: np.ndarray
    mesh: str | None
    cls: str  # default class the geom resolved to
    group: int
    contype: int
    conaffinity: int


@dataclass
class MJBody:
    name: str
    parent: int  # index into MJCFModel.bodies, -1 for the world
    pos: np.ndarray
    quat: np.ndarray
    joints: list = field(default_factory=list)
    geoms: list = field(default_factory=list)


@dataclass
class MJMesh:
    name: str
    file: str  # absolute path
    scale: np.ndarray


@dataclass
class MJCFModel:
    bodies: list  # MJBody, parents before children (depth-first order of the file)
    meshes: dict  # name -> MJMesh
    angle: str
    eulerseq: str

    def body_index(self, name: str) -> int:
        for i, b in enumerate(self.bodies):
            if b.name == name:
                return i
        raise KeyError(f"MJCF: no body named {name!r}")

    def subtree(self, root: str) -> "MJCFModel":
        """The bodies under (and including) ``root``, re-rooted: the root's frame is the new
        world frame (its pos/quat become identity) and the root's own joints are dropped."""
        r = self.body_index(root)
        keep = [r]
        for i in range(r + 1, len(self.bodies)):
            p = self.bodies[i].parent
            if p in keep:
                keep.append(i)
        remap = {old: new for new, old in enumerate(keep)}
        out = []
        for old in keep:
            b = self.bodies[old]
            if old == r:
                out.append(MJBody(b.name, -1, np.zeros(3), np.array([1.0, 0, 0, 0]), [], list(b.geoms)))
            else:
                out.append(MJBody(b.name, remap[b.parent], b.pos.copy(), b.quat.copy(), list(b.joints), list(b.geoms)))
        return MJCFModel(out, dict(self.meshes), self.angle, self.eulerseq)


# ---------------------------------------------------------------------------------------------
# parsing


def _floats(s: str | None, n: int | None = None, default=None) -> np.ndarray | None:
    if s is None:
        return None if default is None else np.asarray(default, dtype=np.float64)
    v = np.array([float(t) for t in s.split()], dtype=np.float64)
    if n is not None and v.size != n:
        raise ValueError(f"MJCF: expected {n} numbers, got {s!r}")
    return v


def _resolve_includes(elem: ET.Element, base_dir: str, depth: int = 0) -> None:
    if depth > 20:
        raise ValueError("MJCF: include nesting too deep")
    i = 0
    while i < len(elem):
        child = elem[i]
        if child.tag == "include":
            path = os.path.join(base_dir, child.get("file"))
            inc = ET.parse(path).getroot()
            _resolve_includes(inc, base_dir, depth + 1)
            elem.remove(child)
            for j, sub in enumerate(list(inc)):
                elem.insert(i + j, sub)
            i += len(inc)
        else:
            _resolve_includes(child, base_dir, depth)
            i += 1


class _Defaults:
    """Default classes: class name -> {tag: {attr: value}}, parents folded in."""

    def __init__(self):
        self.classes: dict[str, dict[str, dict[str, str]]] = {"main": {}}

    def add(self, elem: ET.Element, parent: str | None) -> None:
        name = elem.get("class", "main" if parent is None else None)
        if name is None:
            raise ValueError("MJCF: nested <default> without a class")
        # a class starts from its parent's defaults (a top-level one from what "main" holds)
        src = self.classes[parent] if parent is not None else self.classes.get(name, {})
        base = {t: dict(a) for t, a in src.items()}
        for child in elem:
            if child.tag == "default":
                continue
            base.setdefault(child.tag, {}).update(child.attrib)
        self.classes[name] = base
        for child in elem:
            if child.tag == "default":
                self.add(child, name)

    def attrs(self, elem: ET.Element, cls: str) -> dict[str, str]:
        if cls not in self.classes:
            raise ValueError(f"MJCF: unknown default class {cls!r}")
        out = dict(self.classes[cls].get(elem.tag, {}))
        # "general" defaults apply to position/motor/... actuators only; not needed here
        out.update({k: v for k, v in elem.attrib.items() if k != "class"})
        return out


def _euler_quat(e: np.ndarray, seq: str) -> np.ndarray:
    if len(seq) != 3:
        raise ValueError(f"MJCF: bad eulerseq {seq!r}")
    q = np.array([1.0, 0, 0, 0])
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    for angle, ch in zip(e, seq):
        r = _axisangle_quat(axes[ch.lower()], angle)
        # lower case: axes rotate with the frame (intrinsic, post-multiply);
        # upper case: fixed axes (extrinsic, pre-multiply)
        q = quat_mul(q, r) if ch.islower() else quat_mul(r, q)
    return q


def _frame_quat(a: dict[str, str], angle_scale: float, eulerseq: str) -> np.ndarray:
    given = [k for k in ("quat", "axisangle", "euler", "xyaxes", "zaxis") if k in a]
    if len(given) > 1:
        raise ValueError(f"MJCF: several orientations given ({given}) in {a.get('name')!r}")
    if "axisangle" in a:
        v = _floats(a["axisangle"], 4)
        return _axisangle_quat(v[:3], v[3] * angle_scale)
    if "euler" in a:
        return _euler_quat(_floats(a["euler"], 3) * angle_scale, eulerseq)
    if "xyaxes" in a:
        v = _floats(a["xyaxes"], 6)
        x = v[:3] / np.linalg.norm(v[:3])
        y = v[3:] - x * np.dot(x, v[3:])
        y = y / np.linalg.norm(y)
        return mat_to_quat(np.stack([x, y, np.cross(x, y)], axis=1))
    if "zaxis" in a:
        z = _floats(a["zaxis"], 3)
        return _z_to_quat(z)
    q = _floats(a.get("quat"), 4, default=[1, 0, 0, 0])
    return q / np.linalg.norm(q)


def _z_to_quat(z: np.ndarray) -> np.ndarray:
    """Minimal rotation taking (0,0,1) to z (MuJoCo's zaxis / fromto convention)."""
    z = np.asarray(z, dtype=np.float64)
    z = z / np.linalg.norm(z)
    c = z[2]
    axis = np.cross([0.0, 0.0, 1.0], z)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.array([1.0, 0, 0, 0]) if c > 0 else np.array([0.0, 1.0, 0, 0])
    return _axisangle_quat(axis / s, np.arctan2(s, c))


def load_mjcf(path: str) -> MJCFModel:
    """Parse an MJCF file (with its includes) into bodies, joints, geoms and mesh assets."""
    path = os.path.abspath(path)
    base_dir = os.path.dirname(path)
    root = ET.parse(path).getroot()
    _resolve_includes(root, base_dir)

    compiler: dict[str, str] = {}
    for c in root.iter("compiler"):
        compiler.update(c.attrib)
    angle = compiler.get("angle", "degree")
    if angle not in ("degree", "radian"):
        raise ValueError(f"MJCF: bad compiler angle {angle!r}")
    angle_scale = np.pi / 180.0 if angle == "degree" else 1.0
    eulerseq = compiler.get("eulerseq", "xyz")
    if compiler.get("coordinate", "local") != "local":
        raise ValueError("MJCF: only local coordinates are supported")
    assetdir = compiler.get("assetdir", "")
    meshdir = os.path.join(base_dir, compiler.get("meshdir", assetdir))

    defaults = _Defaults()
    for d in root.findall("default"):
        defaults.add(d, None)

    meshes: dict[str, MJMesh] = {}
    for asset in root.findall("asset"):
        for m in asset.findall("mesh"):
            a = defaults.attrs(m, m.get("class", "main"))
            if "file" not in a:
                continue  # vertex-defined meshes are not used by this project
            for k in ("refpos", "refquat"):
                if k in a:
                    raise ValueError(f"MJCF: mesh {k} is not supported")
            name = a.get("name", os.path.splitext(os.path.basename(a["file"]))[0])
            scale = _floats(a.get("scale"), 3, default=[1, 1, 1])
            meshes[name] = MJMesh(name, os.path.normpath(os.path.join(meshdir, a["file"])), scale)

    bodies: list[MJBody] = []

    def parse_body(elem: ET.Element, parent: int, childclass: str) -> None:
        a = dict(elem.attrib)
        pos = _floats(a.get("pos"), 3, default=[0, 0, 0])
        quat = _frame_quat(a, angle_scale, eulerseq)
        body = MJBody(a.get("name", f"body{len(bodies)}"), parent, pos, quat)
        idx = len(bodies)
        bodies.append(body)
        cc = a.get("childclass", childclass)
        for child in elem:
            tag = child.tag
            if tag == "frame":
                raise NotImplementedError("MJCF: <frame> is not supported")
            if tag == "joint":
                ja = defaults.attrs(child, child.get("class", cc))
                jtype = ja.get("type", "hinge")
                if jtype == "free":
                    continue
                if jtype not in ("hinge", "slide"):
                    raise NotImplementedError(f"MJCF: joint type {jtype!r}")
                axis = _floats(ja.get("axis"), 3, default=[0, 0, 1])
                axis = axis / np.linalg.norm(axis)
                rng = _floats(ja.get("range"), 2, default=[0, 0])
                ref = float(ja.get("ref", 0.0))
                if jtype == "hinge":
                    rng = rng * angle_scale
                    ref = ref * angle_scale
                lim = ja.get("limited", "auto")
                limited = lim == "true" or (lim == "auto" and "range" in ja)
                body.joints.append(
                    MJJoint(ja.get("name", f"joint{len(body.joints)}"), jtype, axis,
                            _floats(ja.get("pos"), 3, default=[0, 0, 0]), rng, limited, ref)
                )
            elif tag == "freejoint":
                continue
            elif tag == "geom":
                cls = child.get("class", cc)
                ga = defaults.attrs(child, cls)
                gtype = ga.get("type", "sphere")
                size = _floats(ga.get("size"), None, default=[0.0])
                if "fromto" in ga:
                    ft = _floats(ga["fromto"], 6)
                    p0, p1 = ft[:3], ft[3:]
                    gpos = 0.5 * (p0 + p1)
                    gquat = _z_to_quat(p0 - p1)  # MuJoCo's fromto frame: z from "to" towards "from"
                    size = np.array([size[0], 0.5 * np.linalg.norm(p1 - p0)])
                else:
                    gpos = _floats(ga.get("pos"), 3, default=[0, 0, 0])
                    gquat = _frame_quat(ga, angle_scale, eulerseq)
                body.geoms.append(
                    MJGeom(ga.get("name"), gtype, gpos, gquat, size, ga.get("mesh"), cls,
                           int(ga.get("group", 0)), int(ga.get("contype", 1)), int(ga.get("conaffinity", 1)))
                )
            elif tag == "body":
                parse_body(child, idx, cc)

    for wb in root.findall("worldbody"):
        for child in wb:
            if child.tag == "body":
                parse_body(child, -1, "main")
            elif child.tag == "frame":
                raise NotImplementedError("MJCF: <frame> is not supported")
    return MJCFModel(bodies, meshes, angle, eulerseq)

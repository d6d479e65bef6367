"""Palm-rooted ShadowHand MJCF files for the simulator: the right hand and its exact mirror image.

The source is the ``robot0`` hand of gymnasium-robotics (``envs/assets/hand/robot.xml``). The
generated right hand keeps the subtree of ``robot0:palm`` with its collision primitives (class
``robot0:DC_Hand``: capsules and boxes), inertials and the 22 finger joints; it drops the forearm,
the wrist joints, visual meshes, sites, tendons, actuators and self-contact pairs. The palm frame is
the root (identity), so a pose's palm transform places the whole hand. Every body has
``gravcomp="1"``: the protocol applies no gravity to the hands.

The left hand is the reflection of the right through the palm frame's y = 0 plane, M = diag(1,-1,1):
positions p -> M p, rotations R -> M R M (quaternion (w, x, y, z) -> (w, -x, y, -z)), hinge axes
a -> -M a (M R(a, q) M = R(-M a, q), so the same angle value gives the mirrored motion), unchanged
joint names, limits and primitive sizes (boxes and capsules are symmetric under the reflection of
their own frames). Files are written once per side into a cache folder keyed by the source's hash.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pathlib
import xml.etree.ElementTree as ET

import numpy as np

from dhagrasp_warp._hand_assets import COLLISION_CLASS, hand_asset_dir
from dhagrasp_warp._hand_assets import MIRROR_M as MIRROR  # the left hand's reflection M (palm frame y -> -y)
from dhagrasp_warp._hand_assets import ROOT_BODY as PALM_BODY

JOINT_DEFAULTS = {"damping": "0.1", "armature": "0.001", "frictionloss": "0.001"}  # robot0:asset_class
GEOM_DEFAULTS = {"contype": "1", "conaffinity": "0", "condim": "3", "friction": "1 0.005 0.001"}
_FORMAT_VERSION = "2"


def source_mjcf() -> pathlib.Path:
    """Path of gymnasium-robotics' ``robot.xml`` (the DexGraspNet / OpenAI ShadowHand)."""
    path = pathlib.Path(hand_asset_dir()) / "hand" / "robot.xml"
    if not path.is_file():
        raise FileNotFoundError(f"ShadowHand MJCF not found at {path}")
    return path


def mirror_quat(q) -> np.ndarray:
    """Quaternion (w, x, y, z) of M R M for the rotation R of q."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    return np.array([w, -x, y, -z])


def _fmt(v) -> str:
    return " ".join(f"{float(x) + 0.0:.9g}" for x in np.atleast_1d(v))


def _vec(el: ET.Element, key: str, default) -> np.ndarray:
    return np.array([float(s) for s in el.get(key, default).split()])


def _orientation(el: ET.Element) -> np.ndarray:
    """An element's frame rotation as a unit quaternion (w, x, y, z); quat or axisangle (radians)."""
    if "quat" in el.attrib:
        q = _vec(el, "quat", "1 0 0 0")
        return q / np.linalg.norm(q)
    if "axisangle" in el.attrib:
        a = _vec(el, "axisangle", "0 0 1 0")
        axis = a[:3] / np.linalg.norm(a[:3])
        return np.concatenate([[np.cos(a[3] / 2)], np.sin(a[3] / 2) * axis])
    if any(k in el.attrib for k in ("euler", "xyaxes", "zaxis")):
        raise ValueError(f"{el.get('name')}: unsupported orientation attribute in {source_mjcf()}")
    return np.array([1.0, 0.0, 0.0, 0.0])


def _frame(el: ET.Element, out: ET.Element, mirror: bool) -> None:
    pos, quat = _vec(el, "pos", "0 0 0"), _orientation(el)
    if mirror:
        pos, quat = MIRROR @ pos, mirror_quat(quat)
    out.set("pos", _fmt(pos))
    out.set("quat", _fmt(quat))


def _convert_body(src: ET.Element, mirror: bool, root: bool = False) -> ET.Element:
    body = ET.Element("body", name=src.get("name"), gravcomp="1")  # no gravity on the hands
    if not root:
        _frame(src, body, mirror)
    for child in src:
        if child.tag == "inertial":
            inertial = ET.SubElement(body, "inertial", mass=child.get("mass"), diaginertia=child.get("diaginertia"))
            _frame(child, inertial, mirror)
        elif child.tag == "joint" and not child.get("name", "").startswith("robot0:WRJ"):
            axis = _vec(child, "axis", "0 0 1")
            axis = -MIRROR @ axis if mirror else axis
            pos = _vec(child, "pos", "0 0 0")
            pos = MIRROR @ pos if mirror else pos
            joint = ET.SubElement(body, "joint", name=child.get("name"), type="hinge", pos=_fmt(pos), axis=_fmt(axis))
            joint.set("limited", "true")
            joint.set("range", child.get("range"))
            for key, value in JOINT_DEFAULTS.items():
                joint.set(key, child.get(key, value))
        elif child.tag == "geom" and child.get("class") == COLLISION_CLASS:
            if child.get("type") not in ("box", "capsule", "sphere"):
                raise ValueError(f"{child.get('name')}: collision geom type {child.get('type')} is not a primitive")
            geom = ET.SubElement(body, "geom", name=child.get("name"), type=child.get("type"), size=child.get("size"))
            _frame(child, geom, mirror)
            for key, value in GEOM_DEFAULTS.items():
                geom.set(key, child.get(key, value))
        elif child.tag == "body":
            body.append(_convert_body(child, mirror))
    return body


def palm_body_element(side: str) -> ET.Element:
    """The generated ``<body name="robot0:palm">`` tree of one hand, palm frame at the identity."""
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    tree = ET.parse(source_mjcf())
    palm = next((b for b in tree.iter("body") if b.get("name") == PALM_BODY), None)
    if palm is None:
        raise ValueError(f"{source_mjcf()}: no body named {PALM_BODY}")
    return _convert_body(palm, mirror=side == "left", root=True)


def _cache_dir() -> pathlib.Path:
    root = os.environ.get("DHAGRASP_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "dhagrasp_warp")
    return pathlib.Path(root) / "mjcf"


def hand_mjcf(side: str = "right", cache_dir: str | os.PathLike | None = None) -> pathlib.Path:
    """Path of the palm-rooted MJCF of one hand ("right" or "left"), generated on first use and cached."""
    digest = hashlib.sha1(source_mjcf().read_bytes() + _FORMAT_VERSION.encode()).hexdigest()[:12]
    folder = pathlib.Path(cache_dir) if cache_dir is not None else _cache_dir()
    path = folder / f"shadowhand_{side}_{digest}.xml"
    if path.is_file():
        return path
    doc = ET.Element("mujoco", model=f"shadowhand_{side}")
    ET.SubElement(doc, "compiler", angle="radian", autolimits="true")
    ET.SubElement(doc, "worldbody").append(palm_body_element(side))
    ET.indent(doc)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    ET.ElementTree(doc).write(tmp, encoding="unicode")
    os.replace(tmp, path)  # atomic: parallel test workers never read a half-written file
    return path


def finger_joint_names(side: str = "right") -> list[str]:
    """The 22 joint names of the generated hand in tree order (DexGraspNet's order)."""
    return list(_joint_names(side))


@functools.lru_cache(maxsize=2)
def _joint_names(side: str) -> tuple[str, ...]:
    # parsing the source MJCF takes ~0.3 s on the 2-core CPU, and every scene's trials are written by these names
    return tuple(j.get("name") for j in palm_body_element(side).iter("joint"))


def actuator_force_limits(side: str = "right") -> np.ndarray:
    """(22,) drive torque limits [N m] of the hand's joints in :func:`finger_joint_names` order: the
    ``forcerange`` of robot0's position actuators (``shared.xml`` beside robot.xml). The distal joints
    J0 of the four fingers have no actuator of their own (robot0 couples them to J1 by a tendon):
    they take their finger's J1 limit."""
    path = source_mjcf().parent / "shared.xml"
    limits = {}
    for act in ET.parse(path).iter("position"):
        if act.get("joint") and act.get("forcerange"):
            limits[act.get("joint")] = max(abs(float(x)) for x in act.get("forcerange").split())
    out = []
    for name in finger_joint_names(side):
        key = name if name in limits else name[:-1] + "1"
        if key not in limits:
            raise ValueError(f"{path}: no actuator forcerange for joint {name}")
        out.append(limits[key])
    return np.array(out)

"""The same trials in MuJoCo's own C simulator (the ``mujoco`` package, CPU, one trial at a time).

It is the yardstick the batched Newton solvers are compared against (docs/validation.md): the scene
is composed from the same generated hand MJCF, the same object hulls and inertia, the same drive
gains and contact parameters (solref from ke/kd as Newton maps them), elliptic cone, impratio,
multi-point convex contacts and implicitfast integration. One model per object; each trial writes
its palm placements, joint angles, drive targets, friction and gravity into the model and data.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET

import numpy as np

from ..pose import JOINTS
from ..rotation import xyzw_to_wxyz
from .hand_model import palm_body_element
from .scene import MIN_FRICTION, ObjectGeometry, SimSettings, TrialBatch, pose_transforms


def _prefixed(side: str) -> ET.Element:
    body = copy.deepcopy(palm_body_element(side))
    for el in body.iter():
        if "name" in el.attrib:
            el.set("name", f"{side}/{el.get('name')}")
    return body


def scene_xml(geometry: ObjectGeometry, sides: tuple[str, ...], settings: SimSettings) -> str:
    """MJCF text of hands + free object; poses, friction and gravity are set per trial."""
    solref = f"{2.0 / settings.contact_kd:.9g} {settings.contact_kd / (2.0 * np.sqrt(settings.contact_ke)):.9g}"
    doc = ET.Element("mujoco", model="grasp_trial")
    ET.SubElement(doc, "compiler", angle="radian", autolimits="true")
    option = ET.SubElement(
        doc, "option", timestep=f"{settings.dt:.9g}", cone="elliptic", impratio=f"{settings.impratio:g}",
        integrator="implicitfast", iterations=str(settings.iterations), ls_iterations=str(settings.ls_iterations),
        tolerance=f"{settings.tolerance:.9g}", ls_tolerance=f"{settings.ls_tolerance:.9g}",
        ccd_iterations=str(settings.ccd_iterations), jacobian=settings.jacobian,
    )
    ET.SubElement(option, "flag", multiccd="enable" if settings.multiccd else "disable")
    ET.SubElement(doc, "default").append(ET.Element("geom", solref=solref))
    asset = ET.SubElement(doc, "asset")
    world = ET.SubElement(doc, "worldbody")
    actuator = ET.SubElement(doc, "actuator")
    for side in sides:
        hand = _prefixed(side)
        world.append(hand)
        limits = settings.drive_force_limits(side)
        for k, joint in enumerate(hand.iter("joint")):
            act = ET.SubElement(
                actuator, "position", joint=joint.get("name"), kp=f"{settings.drive_ke:g}",
                kv=f"{settings.drive_kd:g}", ctrlrange=joint.get("range"),
            )
            if limits is not None:  # the drive's torque clamped, as Newton's joint effort limit
                act.set("forcelimited", "true")
                act.set("forcerange", f"{-limits[k]:.9g} {limits[k]:.9g}")
    obj = ET.SubElement(world, "body", name="object")
    ET.SubElement(obj, "freejoint", name="object")
    I = geometry.inertia
    ET.SubElement(
        obj, "inertial", pos=" ".join(f"{x:.9g}" for x in geometry.com), mass=f"{geometry.mass:.9g}",
        fullinertia=" ".join(f"{x:.9g}" for x in (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])),
    )
    for i, (v, f) in enumerate(geometry.hulls):
        ET.SubElement(asset, "mesh", name=f"hull{i}", vertex=" ".join(f"{x:.9g}" for x in v.ravel()),
                      face=" ".join(str(int(x)) for x in f.ravel()))
        ET.SubElement(obj, "geom", name=f"object_hull{i}", type="mesh", mesh=f"hull{i}", contype="1",
                      conaffinity="1", condim="3", density="0")
    return ET.tostring(doc, encoding="unicode")


class MujocoReference:
    """Runs a :class:`TrialBatch` trial by trial in MuJoCo C; same outputs as ``BatchedScene``."""

    def __init__(self, geometry: ObjectGeometry, sides: tuple[str, ...], settings: SimSettings):
        import mujoco

        self.mujoco, self.settings, self.sides = mujoco, settings, sides
        self.model = mujoco.MjModel.from_xml_string(scene_xml(geometry, sides, settings))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self.object_geoms = np.flatnonzero(m.geom_bodyid == self.object_body)
        self.hand_geoms = np.flatnonzero(m.geom_bodyid != self.object_body)
        self.roots = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{s}/robot0:palm") for s in sides]
        self.hand_joints = [np.array([j for j in range(m.njnt) if m.joint(j).name.startswith(f"{s}/")]) for s in sides]
        self.object_qpos = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")]

    def run_trial(self, trials: TrialBatch, w: int, motion: list | None = None) -> tuple[np.ndarray, bool]:
        """Simulate world ``w`` of ``trials``; return the final object transform (p, quat xyzw) and contact.
        A ``motion`` list receives the object's transform at the start and after every frame."""
        mj, m, d, s = self.mujoco, self.model, self.data, self.settings
        mj.mj_resetData(m, d)
        ctrl = []
        for root, joints, pose, goal in zip(self.roots, self.hand_joints,
                                               (trials.right_pose, trials.left_pose),
                                               (trials.right_target, trials.left_target)):
            X = pose_transforms(pose[w:w + 1])[0]
            m.body_pos[root] = X[:3]
            m.body_quat[root] = xyzw_to_wxyz(X[3:7])
            lo, hi = m.jnt_range[joints].T
            d.qpos[m.jnt_qposadr[joints]] = np.clip(pose[w, JOINTS], lo, hi)
            ctrl.append(np.clip(goal[w], lo, hi))
        d.ctrl[:] = np.concatenate(ctrl)
        d.qpos[self.object_qpos:self.object_qpos + 7] = [0, 0, 0, 1, 0, 0, 0]
        m.geom_friction[:, 0] = max(float(trials.friction[w]), MIN_FRICTION)
        m.opt.gravity[:] = trials.gravity_dir[w] * s.gravity
        if motion is not None:
            mj.mj_kinematics(m, d)
            motion.append(self._object_pose())
        for i in range(s.steps):
            mj.mj_step(m, d)
            if motion is not None and ((i + 1) % s.substeps == 0 or i + 1 == s.steps):
                mj.mj_kinematics(m, d)
                motion.append(self._object_pose())
        mj.mj_kinematics(m, d)  # positions of the final state (mj_step integrates after computing them)
        return self._object_pose(), self._touching()

    def _object_pose(self) -> np.ndarray:
        p = self.data.xpos[self.object_body].copy()
        wxyz = self.data.xquat[self.object_body]
        return np.concatenate([p, wxyz[1:], wxyz[:1]])

    def _touching(self) -> bool:
        tol = self.settings.contact_tolerance
        fromto = np.zeros(6)
        for g in self.object_geoms:
            for h in self.hand_geoms:
                if self.mujoco.mj_geomDistance(self.model, self.data, int(h), int(g), tol, fromto) < tol:
                    return True
        return False

    def run(self, trials: TrialBatch) -> tuple[np.ndarray, np.ndarray]:
        """All worlds of ``trials``: (W, 7) final object transforms and (W,) contact flags."""
        return self.run_recorded(trials, ())[:2]

    def run_recorded(self, trials: TrialBatch, record) -> tuple[np.ndarray, np.ndarray, dict]:
        """:meth:`run`, and ``{w: (T, 7)}`` the object's transform at every frame (start included)
        of the worlds ``record``."""
        record, motion, out = set(record), {}, []
        for w in range(trials.world_count):
            frames = [] if w in record else None
            out.append(self.run_trial(trials, w, frames))
            if frames is not None:
                motion[w] = np.array(frames)
        return np.array([o[0] for o in out]), np.array([o[1] for o in out]), motion

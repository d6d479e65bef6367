"""DexGraspNet's "squeeze" drive targets: each link near the object is pushed ``depth`` into it.

For every hand collision geom within ``reach`` of the object, its closest point should move
``depth`` along the unit direction u to the object's closest point (inward where it already
penetrates); motion along the surface is free. The joint change is the minimum-norm least-squares
solution of ``u^T J dq = depth`` over those points (J the point Jacobian of the hand's joints,
from MuJoCo C), clipped to the joint limits. The
squeezed angles are both the start pose and the drive target, as in DexGraspNet.
"""

from __future__ import annotations

import numpy as np

from ..pose import JOINTS
from ..rotation import xyzw_to_wxyz
from .reference import MujocoReference
from .scene import ObjectGeometry, SimSettings, pose_transforms


def squeeze_poses(geometry: ObjectGeometry, right_pose: np.ndarray, left_pose: np.ndarray | None,
                  depth: float = 1e-3, reach: float = 1e-2, settings: SimSettings | None = None):
    """(right, left) poses whose joint angles are squeezed ``depth`` metres into the object."""
    import mujoco

    sides = ("right",) if left_pose is None else ("right", "left")
    ref = MujocoReference(geometry, sides, settings or SimSettings())
    m, d = ref.model, ref.data
    poses = [np.array(right_pose, np.float64)] + ([] if left_pose is None else [np.array(left_pose, np.float64)])
    jacp = np.zeros((3, m.nv))
    fromto = np.zeros(6)
    for i in range(len(poses[0])):
        for root, joints, pose in zip(ref.roots, ref.hand_joints, poses):
            X = pose_transforms(pose[i:i + 1])[0]
            m.body_pos[root], m.body_quat[root] = X[:3], xyzw_to_wxyz(X[3:7])
            d.qpos[m.jnt_qposadr[joints]] = pose[i, JOINTS]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for root, joints, pose in zip(ref.roots, ref.hand_joints, poses):
            rows, targets = [], []
            for h in ref.hand_geoms:
                if not _in_subtree(m, int(m.geom_bodyid[h]), root):
                    continue
                dist, ft = reach, None
                for g in ref.object_geoms:
                    g_dist = mujoco.mj_geomDistance(m, d, int(h), int(g), reach, fromto)
                    if g_dist < dist:
                        dist, ft = g_dist, fromto.copy()
                if ft is None or np.linalg.norm(ft[3:] - ft[:3]) < 1e-12:
                    continue
                u = (ft[3:] - ft[:3]) / np.linalg.norm(ft[3:] - ft[:3]) * (1.0 if dist > 0 else -1.0)
                mujoco.mj_jac(m, d, jacp, None, ft[:3], int(m.geom_bodyid[h]))
                rows.append(u @ jacp[:, m.jnt_dofadr[joints]])  # motion of the point along u
                targets.append(depth)
            if rows:
                dq = np.linalg.lstsq(np.array(rows), np.array(targets), rcond=None)[0]  # minimum norm
                pose[i, JOINTS] = np.clip(pose[i, JOINTS] + dq, m.jnt_range[joints, 0], m.jnt_range[joints, 1])
    return poses[0], (poses[1] if left_pose is not None else None)


def _in_subtree(m, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(m.body_parentid[body])
    return False

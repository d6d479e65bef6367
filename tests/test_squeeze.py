"""Squeeze poses from the project's kernels (dhagrasp_warp.squeeze) against MuJoCo C."""

import numpy as np
import pytest
import torch
import trimesh

from dhagrasp_warp.energies import MeshSDF
from dhagrasp_warp.hand import ShadowHand
from dhagrasp_warp.squeeze import contact_links, point_jacobians, squeeze_hand, squeeze_pairs

IDENTITY = np.concatenate([np.zeros(3), [1.0, 0, 0, 0, 1.0, 0], np.zeros(22)])[None]  # palm at the origin, straight


@pytest.fixture(scope="module")
def right():
    return ShadowHand("right", dtype=torch.float64)


def fingertip_box(y_sign: float = 1.0):
    """A 1 cm box 0.5 mm in front (-y) of the straight index fingertip (the left hand: y mirrored)."""
    box = trimesh.creation.box(extents=[0.01, 0.01, 0.01])
    box.apply_translation([0.033, y_sign * (-0.00705 - 0.0005 - 0.005), 0.181])
    return box


def test_fingertip_squeeze_matches_the_mujoco_c_version(right):
    from dhagrasp_warp.sim.scene import object_geometry
    from dhagrasp_warp.sim.squeeze import squeeze_poses

    box = fingertip_box()
    ours = squeeze_hand(right, MeshSDF(box.vertices, box.faces), IDENTITY, 1.0, depth=1e-3, reach=1.5e-3).numpy()
    reference, _ = squeeze_poses(object_geometry(box.vertices, box.faces, 1000.0), IDENTITY, None, 1e-3, 1.5e-3)
    dq, dq_ref = ours[0, 9:] - IDENTITY[0, 9:], reference[0, 9:] - IDENTITY[0, 9:]
    assert set(np.flatnonzero(np.abs(dq) > 1e-9)) == {1, 2, 3}  # only the index finger flexes (FFJ2..0)
    np.testing.assert_allclose(dq, dq_ref, atol=2e-4)  # visual mesh vs capsule: 10.06 vs 9.96 mrad
    np.testing.assert_array_equal(ours[0, :9], IDENTITY[0, :9])  # wrist fixed


def test_left_hand_squeeze_is_the_mirror_of_the_right(right):
    box, mirrored = fingertip_box(), fingertip_box(-1.0)
    r, _ = squeeze_pairs(right, MeshSDF(box.vertices, box.faces), IDENTITY, None, [1.0], reach=1.5e-3)
    r2, l = squeeze_pairs(right, MeshSDF(mirrored.vertices, mirrored.faces), IDENTITY, IDENTITY, [1.0],
                          reach=1.5e-3)
    np.testing.assert_allclose(l.numpy(), r.numpy(), atol=1e-6)
    np.testing.assert_array_equal(r2.numpy(), IDENTITY)  # the right hand does not reach the mirrored box


@pytest.fixture(scope="module")
def demo_grasps():
    from dhagrasp_warp.demo import demo_object

    code = "demo-bottle-000"
    from importlib.resources import files

    with np.load(files("dhagrasp_warp") / "data" / "demo_seeds.npz") as z:
        pose, scale = z[f"{code}.right_pose"][:4], z[f"{code}.scale"][:4]
    obj = demo_object(code)
    return MeshSDF(obj.vertices, obj.faces), pose, scale


def test_point_jacobians_equal_mujocos(right, demo_grasps):
    import mujoco

    from dhagrasp_warp.sim.hand_model import hand_mjcf
    from dhagrasp_warp.sim.scene import pose_transforms

    sdf, pose, scale = demo_grasps
    c = contact_links(right, sdf, pose, scale)
    assert c.contact.sum(1).min() >= 2  # every demo grasp touches with several links
    J = point_jacobians(right, pose, c.point).numpy()
    m = mujoco.MjModel.from_xml_path(str(hand_mjcf("right")))
    d = mujoco.MjData(m)
    jacp = np.zeros((3, m.nv))
    for k in range(len(pose)):
        X = pose_transforms(pose[k:k + 1])[0]
        m.body_pos[1], m.body_quat[1] = X[:3], [X[6], X[3], X[4], X[5]]
        d.qpos[:] = pose[k, 9:]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for li, name in enumerate(right.link_names):
            mujoco.mj_jac(m, d, jacp, None, c.point[k, li].numpy(), mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name))
            np.testing.assert_allclose(J[k, li], jacp, atol=1e-9, err_msg=name)


def test_contact_links_press_depth_into_the_object(right, demo_grasps):
    """To first order every contact link's closest point moves ``depth`` along the inward normal
    (all directions used: min_lever 0); the default cut-off bounds the step."""
    sdf, pose, scale = demo_grasps
    depth = 1e-4
    squeezed = squeeze_hand(right, sdf, pose, scale, depth=depth, min_lever=0.0)
    bounded = squeeze_hand(right, sdf, pose, scale) - torch.as_tensor(pose)
    assert bounded[:, 9:].abs().max() <= np.sqrt(right.n_links) * 1e-3 / 5e-3  # ||pinv|| <= 1 / min_lever
    lo, hi = right.joint_lower.numpy(), right.joint_upper.numpy()
    c = contact_links(right, sdf, pose, scale)
    J = point_jacobians(right, pose, c.point)
    moved = ((c.inward[..., None] * J).sum(-2) @ (squeezed[:, 9:] - torch.as_tensor(pose[:, 9:]))[..., None])[..., 0]
    free = ((squeezed[:, 9:].numpy() > lo + 1e-9) & (squeezed[:, 9:].numpy() < hi - 1e-9)).all(1)
    assert free.sum() >= 2
    for k in np.flatnonzero(free):
        np.testing.assert_allclose(moved[k][c.contact[k]].numpy(), depth, rtol=1e-6)
        R, t = (a.numpy() for a in right.link_frames(squeezed[k:k + 1]))  # the real (non-linear) motion
        R0, t0 = (a.numpy() for a in right.link_frames(torch.as_tensor(pose[k:k + 1])))
        p = c.point[k].numpy()
        local = np.einsum("lji,lj->li", R0[0], p - t0[0])
        x = np.einsum("lij,lj->li", R[0], local) + t[0]
        along = np.einsum("li,li->l", x - p, c.inward[k].numpy())[c.contact[k].numpy()]
        np.testing.assert_allclose(along, depth, rtol=0.05)


def test_squeeze_bad_input(right, demo_grasps):
    sdf, pose, scale = demo_grasps
    with pytest.raises(ValueError, match="depth"):
        squeeze_hand(right, sdf, pose, scale, depth=-1.0)
    with pytest.raises(ValueError, match="finite"):
        squeeze_hand(right, sdf, np.full((1, 31), np.nan), [1.0])
    with pytest.raises(ValueError, match=r"\(N, 31\)"):
        squeeze_hand(right, sdf, np.zeros((1, 30)), [1.0])
    np.testing.assert_array_equal(squeeze_hand(right, sdf, pose, scale, depth=0.0).numpy(), pose)

"""ShadowHand: kinematics against MuJoCo's own, the exact left mirror, qpos I/O, gradients."""

import copy
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dhagrasp_warp.hand import (
    JOINT_NAMES,
    MIRROR_M,
    POSE_DIM,
    HandPart,
    ShadowHand,
    hand_asset_dir,
    kinematic_tree,
    mirror_pose,
)
from dhagrasp_warp.rotation import matrix_to_rot6d

D = torch.float64

DEXGRASPNET_ORDER = [
    "FFJ3", "FFJ2", "FFJ1", "FFJ0", "MFJ3", "MFJ2", "MFJ1", "MFJ0", "RFJ3", "RFJ2", "RFJ1", "RFJ0",
    "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0", "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
]


@pytest.fixture(scope="module")
def right():
    return ShadowHand("right", dtype=D, n_surface_points=1024, seed=0)


@pytest.fixture(scope="module")
def left():
    return ShadowHand("left", dtype=D, n_surface_points=1024, seed=0)


def random_poses(hand, n, seed, margin=0.0):
    g = np.random.default_rng(seed)
    lo, hi = hand.joint_lower.cpu().numpy(), hand.joint_upper.cpu().numpy()
    theta = g.uniform(lo - margin, hi + margin, size=(n, 22))
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = g.normal(scale=0.2, size=(n, 3))
    pose = np.concatenate([t, R[:, :, 0], R[:, :, 1], theta], axis=1)
    return torch.tensor(pose, dtype=D), R, t, theta


def _on_mesh(pts, V, F, tol=1e-9):
    """(n,) bool: the point lies on some triangle (plane distance < tol, barycentric >= -1e-9)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    n2 = np.einsum("fk,fk->f", n, n)
    keep = n2 > 0
    a, e1, e2, n, n2 = a[keep], e1[keep], e2[keep], n[keep], n2[keep]
    out = np.zeros(len(pts), dtype=bool)
    for i, x in enumerate(pts):
        d = x - a
        plane = np.abs(np.einsum("fk,fk->f", d, n)) / np.sqrt(n2)
        u = np.einsum("fk,fk->f", np.cross(d, e2), n) / n2
        v = np.einsum("fk,fk->f", np.cross(e1, d), n) / n2
        out[i] = np.any((plane < tol) & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9))
    return out


# ----------------------------------------------------------------------------------------------
# basics


def test_api_basics(right):
    assert list(JOINT_NAMES) == ["robot0:" + n for n in DEXGRASPNET_ORDER]
    assert right.joint_names == list(JOINT_NAMES)
    assert right.side == "right" and right.device == torch.device("cpu")
    assert right.link_names[0] == "robot0:palm"
    assert len(right.link_names) == 21
    assert not {"robot0:forearm", "robot0:wrist", "robot0:thbase", "robot0:thhub"} & set(right.link_names)
    assert len(right.link_meshes) == 21 and len(right.collision_geoms) == 21
    # limits (rad) as in DESIGN.md
    lim = dict(zip(right.joint_names, zip(right.joint_lower.tolist(), right.joint_upper.tolist())))
    for f in ("FF", "MF", "RF", "LF"):
        assert lim[f"robot0:{f}J3"] == pytest.approx((-0.349, 0.349))
        for j in (2, 1, 0):
            assert lim[f"robot0:{f}J{j}"] == pytest.approx((0.0, 1.571))
    assert lim["robot0:LFJ4"] == pytest.approx((0.0, 0.785))
    assert lim["robot0:THJ4"] == pytest.approx((-1.047, 1.047))
    assert lim["robot0:THJ3"] == pytest.approx((0.0, 1.222))
    assert lim["robot0:THJ2"] == pytest.approx((-0.209, 0.209))
    assert lim["robot0:THJ1"] == pytest.approx((-0.524, 0.524))
    assert lim["robot0:THJ0"] == pytest.approx((-1.571, 0.0))
    N = right.n_surface_points
    assert right.local_points.shape == (N, 3) and right.point_link.shape == (N,)
    assert right.point_part.dtype == torch.int64 and right.point_link.dtype == torch.int64
    assert right.fingertip_mask.dtype == torch.bool
    assert torch.equal(right.fingertip_index, torch.nonzero(right.fingertip_mask)[:, 0])
    assert set(right.point_part.tolist()) == {int(p) for p in HandPart}
    tip_links = {right.link_names[i] for i in right.point_link[right.fingertip_mask].tolist()}
    assert tip_links == {f"robot0:{f}distal" for f in ("ff", "mf", "rf", "lf", "th")}
    parts = dict(zip(right.link_names, right.link_parts))
    assert parts["robot0:palm"] == HandPart.PALM and parts["robot0:thdistal"] == HandPart.THUMB
    assert parts["robot0:ffknuckle"] == HandPart.INDEX and parts["robot0:lfdistal"] == HandPart.LITTLE
    for name, (V, F) in zip(right.link_names, right.link_meshes):
        assert V.dtype == np.float64 and F.dtype == np.int64 and V.shape[1] == 3 and F.shape[1] == 3
    # placeholder boxes are not collision geometry; collision geoms are capsules / boxes
    names = [g["name"] for gs in right.collision_geoms for g in gs]
    assert "robot0:V_thbase" not in names and "robot0:C_thdistal" in names
    assert {g["type"] for gs in right.collision_geoms for g in gs} == {"capsule", "box"}


def test_shapes_and_dtypes():
    h = ShadowHand("right", n_surface_points=256)
    pose = h.canonical_pose(3)
    assert pose.dtype == torch.float32 and pose.shape == (3, POSE_DIM)
    assert h.link_transforms(pose).shape == (3, 21, 4, 4)
    assert h.surface_points(pose).shape == (3, 256, 3)
    v, f = h.mesh(pose)
    assert v.shape == (3, h.vertex_link.shape[0], 3) and f.dtype == torch.int64
    assert int(f.max()) == v.shape[1] - 1
    assert h.surface_points(pose[0]).shape == (256, 3)  # unbatched
    assert h.surface_points(pose.reshape(3, 1, POSE_DIM)).shape == (3, 1, 256, 3)


def test_sampling_is_seeded_and_area_weighted(right):
    a = ShadowHand("right", dtype=D, n_surface_points=1024, seed=0)
    b = ShadowHand("right", dtype=D, n_surface_points=1024, seed=1)
    assert torch.equal(a.local_points, right.local_points)
    assert not torch.equal(a.local_points, b.local_points)
    # points lie on their link's mesh (some triangle holds each: in its plane, barycentric >= 0)
    for li, (V, F) in enumerate(right.link_meshes):
        pts = right.local_points[right.point_link == li].numpy()
        nrm = right.local_normals[right.point_link == li].numpy()
        if len(pts) == 0:
            continue
        assert _on_mesh(pts, V, F).all(), right.link_names[li]
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
        assert not _on_mesh(pts + 1e-4 * nrm, V, F).any()
    # area weighting: share of points per link ~ share of area
    big = ShadowHand("right", dtype=D, n_surface_points=20000, seed=3)
    areas = np.array([0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
                      for V, F in big.link_meshes])
    share = np.bincount(big.point_link.numpy(), minlength=21) / 20000
    np.testing.assert_allclose(share, areas / areas.sum(), atol=0.01)


def test_link_meshes_wind_outward(right, left):
    for (V, F), (VL, FL) in zip(right.link_meshes, left.link_meshes):
        vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
        voll = np.einsum("ij,ij->i", VL[FL[:, 0]], np.cross(VL[FL[:, 1]], VL[FL[:, 2]])).sum() / 6
        assert vol > 0 and voll == pytest.approx(vol, rel=1e-12)
        np.testing.assert_array_equal(VL, V @ MIRROR_M)


# ----------------------------------------------------------------------------------------------
# forward kinematics against MuJoCo


def _palm_rooted_mjcf() -> str:
    """A standalone MJCF: robot0's palm subtree with a free joint (WRJ0 removed), the defaults
    of shared.xml and the meshes of shared_asset.xml; written here with ElementTree so that
    MuJoCo, not our parser, resolves classes, frames and meshes."""
    assets = hand_asset_dir()
    hand_dir = os.path.join(assets, "hand")
    robot = ET.parse(os.path.join(hand_dir, "robot.xml")).getroot()
    palm = next(b for b in robot.iter("body") if b.get("name") == "robot0:palm")
    palm = copy.deepcopy(palm)
    for j in palm.findall("joint"):
        palm.remove(j)
    palm.insert(0, ET.Element("freejoint", {"name": "palm_free"}))
    palm.set("childclass", "robot0:asset_class")  # inherited from the forearm in robot.xml
    palm.attrib.pop("pos", None)
    shared = ET.parse(os.path.join(hand_dir, "shared.xml")).getroot()
    shared_asset = ET.parse(os.path.join(hand_dir, "shared_asset.xml")).getroot()
    root = ET.Element("mujoco", {"model": "palm_rooted"})
    ET.SubElement(root, "compiler", {"angle": "radian", "meshdir": os.path.join(assets, "stls", "hand")})
    for d in shared.findall("default"):
        root.append(d)
    asset = ET.SubElement(root, "asset")
    for a in shared_asset:  # textures, materials, meshes (the forearm's are not needed)
        if not (a.tag == "mesh" and "forearm" in a.get("name", "")):
            asset.append(a)
    ET.SubElement(root, "option", {"gravity": "0 0 0"})
    wb = ET.SubElement(root, "worldbody")
    wb.append(palm)
    return ET.tostring(root, encoding="unicode")


@pytest.fixture(scope="module")
def mj_palm():
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_string(_palm_rooted_mjcf())
    return mujoco, model


def _set_joints(mujoco, model, data, names, theta):
    for n, v in zip(names, theta):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
        assert j >= 0, n
        data.qpos[model.jnt_qposadr[j]] = v


def test_joint_order_and_limits_match_mujoco(right, mj_palm):
    mujoco, model = mj_palm
    names = [model.joint(i).name for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
    assert names == right.joint_names
    rng = np.array([model.joint(n).range for n in right.joint_names])
    np.testing.assert_allclose(rng[:, 0], right.joint_lower.numpy(), atol=1e-12)
    np.testing.assert_allclose(rng[:, 1], right.joint_upper.numpy(), atol=1e-12)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-9), (torch.float32, 1e-5)])
def test_fk_matches_mujoco_with_free_palm(mj_palm, dtype, tol):
    mujoco, model = mj_palm
    hand = ShadowHand("right", dtype=dtype, n_surface_points=64)
    data = mujoco.MjData(model)
    pose, R, t, theta = random_poses(hand, 16, seed=11)
    T = hand.link_transforms(pose.to(dtype)).to(D).numpy()
    assert T.shape == (16, 21, 4, 4)
    for b in range(16):
        data.qpos[:] = 0
        data.qpos[0:3] = t[b]
        q = Rotation.from_matrix(R[b]).as_quat()
        data.qpos[3:7] = q[[3, 0, 1, 2]]
        _set_joints(mujoco, model, data, hand.joint_names, theta[b])
        mujoco.mj_kinematics(model, data)
        for li, name in enumerate(hand.link_names):
            body = model.body(name).id
            np.testing.assert_allclose(T[b, li, :3, 3], data.xpos[body], atol=tol, rtol=0, err_msg=name)
            np.testing.assert_allclose(T[b, li, :3, :3], data.xmat[body].reshape(3, 3), atol=tol, rtol=0,
                                       err_msg=name)
            np.testing.assert_allclose(T[b, li, 3], [0, 0, 0, 1])


def test_body_frames_of_every_body_match_mujoco(right, mj_palm):
    """body_frames covers the whole tree (thbase, thhub included) in kinematic_tree order; its
    link rows are link_frames exactly."""
    mujoco, model = mj_palm
    data = mujoco.MjData(model)
    pose, R, t, theta = random_poses(right, 4, seed=5)
    Rb, tb = right.body_frames(pose)
    names = [b.name for b in kinematic_tree().bodies]
    assert Rb.shape == (4, len(names), 3, 3) and {"robot0:thbase", "robot0:thhub"} <= set(names)
    Rl, tl = right.link_frames(pose)
    rows = [names.index(n) for n in right.link_names]
    assert torch.equal(Rb[:, rows], Rl) and torch.equal(tb[:, rows], tl)
    for b in range(4):
        data.qpos[:] = 0
        data.qpos[0:3] = t[b]
        data.qpos[3:7] = Rotation.from_matrix(R[b]).as_quat()[[3, 0, 1, 2]]
        _set_joints(mujoco, model, data, right.joint_names, theta[b])
        mujoco.mj_kinematics(model, data)
        for k, name in enumerate(names):
            body = model.body(name).id
            np.testing.assert_allclose(tb[b, k].numpy(), data.xpos[body], atol=1e-9, rtol=0, err_msg=name)
            np.testing.assert_allclose(Rb[b, k].numpy(), data.xmat[body].reshape(3, 3), atol=1e-9, rtol=0, err_msg=name)


def test_fk_matches_mujoco_relative_to_palm_in_the_env_model(right):
    """The unmodified gymnasium-robotics model (forearm, wrist joints moved at random): link
    frames relative to the palm's xpos/xmat must equal ours at the identity palm pose."""
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_path(os.path.join(hand_asset_dir(), "hand", "reach.xml"))
    data = mujoco.MjData(model)
    g = np.random.default_rng(12)
    palm = model.body("robot0:palm").id
    for trial in range(8):
        data.qpos[:] = 0
        theta = g.uniform(right.joint_lower.numpy(), right.joint_upper.numpy())
        _set_joints(mujoco, model, data, right.joint_names, theta)
        _set_joints(mujoco, model, data, ["robot0:WRJ1", "robot0:WRJ0"], g.uniform(-0.4, 0.1, 2))
        mujoco.mj_kinematics(model, data)
        Rp, tp = data.xmat[palm].reshape(3, 3), data.xpos[palm]
        pose = torch.zeros(1, POSE_DIM, dtype=D)
        pose[0, 3] = pose[0, 7] = 1.0
        pose[0, 9:] = torch.tensor(theta)
        T = right.link_transforms(pose)[0].numpy()
        for li, name in enumerate(right.link_names):
            b = model.body(name).id
            rel_R = Rp.T @ data.xmat[b].reshape(3, 3)
            rel_t = Rp.T @ (data.xpos[b] - tp)
            np.testing.assert_allclose(T[li, :3, :3], rel_R, atol=1e-9, err_msg=name)
            np.testing.assert_allclose(T[li, :3, 3], rel_t, atol=1e-9, err_msg=name)


def test_visual_meshes_match_mujoco_geoms(mj_palm):
    """Our merged link meshes (mesh scale, geom pos, default classes) vs MuJoCo's compiled
    mesh vertices placed by geom_xpos / geom_xmat, at a random pose."""
    mujoco, model = mj_palm
    hand = ShadowHand("right", dtype=D, n_surface_points=64)
    data = mujoco.MjData(model)
    pose, R, t, theta = random_poses(hand, 1, seed=13)
    data.qpos[0:3] = t[0]
    data.qpos[3:7] = Rotation.from_matrix(R[0]).as_quat()[[3, 0, 1, 2]]
    _set_joints(mujoco, model, data, hand.joint_names, theta[0])
    mujoco.mj_kinematics(model, data)
    verts, _ = hand.mesh(pose)
    verts = verts[0].numpy()
    vlink = hand.vertex_link.numpy()
    n_checked = 0
    for li, name in enumerate(hand.link_names):
        body = model.body(name).id
        ours = verts[vlink == li]
        theirs = []
        for g in range(model.ngeom):
            if model.geom_bodyid[g] != body or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
                continue
            if model.geom_group[g] != 1:  # visual geoms (class robot0:D_Vizual) are group 1
                continue
            m = model.geom_dataid[g]
            mv = model.mesh_vert[model.mesh_vertadr[m]: model.mesh_vertadr[m] + model.mesh_vertnum[m]]
            theirs.append(mv @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
        theirs = np.concatenate(theirs)
        d1, _ = cKDTree(theirs).query(ours)
        d2, _ = cKDTree(ours).query(theirs)
        assert max(d1.max(), d2.max()) < 2e-6, name  # MuJoCo stores mesh vertices in float32
        n_checked += 1
    assert n_checked == 21


# ----------------------------------------------------------------------------------------------
# the left hand


def _reflect(x, S, c):
    return (x - c) @ S.T + c


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_left_is_exact_mirror(right, left, seed):
    pose, _, _, _ = random_poses(right, 8, seed=20 + seed, margin=0.1)
    g = np.random.default_rng(seed)
    n = g.normal(size=3)
    n /= np.linalg.norm(n)
    c = g.normal(scale=0.1, size=3)
    S = np.eye(3) - 2 * np.outer(n, n)
    pl = mirror_pose(pose, torch.tensor(n), torch.tensor(c))
    pr = right.surface_points(pose).numpy()
    pll = left.surface_points(pl).numpy()
    np.testing.assert_allclose(pll, _reflect(pr, S, c), atol=1e-6, rtol=0)
    assert np.abs(pll - _reflect(pr, S, c)).max() < 1e-12
    vr, fr = right.mesh(pose)
    vl, fl = left.mesh(pl)
    np.testing.assert_allclose(vl.numpy(), _reflect(vr.numpy(), S, c), atol=1e-12, rtol=0)
    assert torch.equal(fl, fr.flip(-1))
    # link frames: proper rotations, R_left = S R_right M, origins reflected
    Tr, Tl = right.link_transforms(pose).numpy(), left.link_transforms(pl).numpy()
    np.testing.assert_allclose(np.linalg.det(Tl[..., :3, :3]), 1.0, atol=1e-12)
    np.testing.assert_allclose(Tl[..., :3, :3], S @ Tr[..., :3, :3] @ MIRROR_M, atol=1e-12)
    np.testing.assert_allclose(Tl[..., :3, 3], _reflect(Tr[..., :3, 3], S, c), atol=1e-12)
    # mirroring twice is the identity (also for a non-orthonormal 6D part), and back to right
    torch.testing.assert_close(mirror_pose(pl, torch.tensor(n), torch.tensor(c)), pose, atol=1e-14, rtol=0)
    raw = pose.clone()
    raw[:, 3:9] *= torch.tensor([1.3, 1.3, 1.3, 0.7, 0.7, 0.7], dtype=D)
    torch.testing.assert_close(mirror_pose(mirror_pose(raw, n, c), n, c), raw, atol=1e-14, rtol=0)
    np.testing.assert_allclose(right.surface_points(mirror_pose(pl, n, c)).numpy(), pr, atol=1e-12)


def test_left_geometry_and_collision_geoms(right, left):
    np.testing.assert_array_equal(left.local_points.numpy(), right.local_points.numpy() @ MIRROR_M)
    np.testing.assert_array_equal(left.local_normals.numpy(), right.local_normals.numpy() @ MIRROR_M)
    assert torch.equal(left.point_link, right.point_link) and torch.equal(left.point_part, right.point_part)
    assert torch.equal(left.joint_lower, right.joint_lower) and torch.equal(left.joint_upper, right.joint_upper)
    from dhagrasp_warp.rotation import quat_to_mat

    for gr, gl in zip(right.collision_geoms, left.collision_geoms):
        for a, b in zip(gr, gl):
            assert a["name"] == b["name"] and a["type"] == b["type"]
            np.testing.assert_allclose(b["pos"], MIRROR_M @ a["pos"])
            np.testing.assert_allclose(quat_to_mat(b["quat"]), MIRROR_M @ quat_to_mat(a["quat"]) @ MIRROR_M,
                                       atol=1e-12)
            np.testing.assert_array_equal(b["size"], a["size"])
    # a left hand seen at identity is the right hand reflected through the palm's y = 0 plane
    pose = right.canonical_pose(1)
    pr = right.surface_points(pose).numpy()
    np.testing.assert_allclose(left.surface_points(pose).numpy(), pr @ MIRROR_M, atol=1e-14)
    # the thumb is on the palm's -y side for the right hand (its thbase sits at y = -0.009)
    th = (right.point_part == HandPart.THUMB).numpy()
    assert pr[0, th, 1].mean() < 0 < left.surface_points(pose).numpy()[0, th, 1].mean()


# ----------------------------------------------------------------------------------------------
# DexGraspNet qpos dicts


def test_qpos_round_trips(right):
    pose, _, _, _ = random_poses(right, 20, seed=30)
    dicts = right.qpos_from_pose(pose)
    assert list(dicts[0].keys()) == right.joint_names + ["WRJRx", "WRJRy", "WRJRz", "WRJTx", "WRJTy", "WRJTz"]
    back = right.pose_from_qpos(dicts)
    torch.testing.assert_close(back, pose, atol=1e-10, rtol=0)
    again = right.qpos_from_pose(back)
    for a, b in zip(dicts, again):
        assert a.keys() == b.keys()
        np.testing.assert_allclose(list(a.values()), list(b.values()), atol=1e-10)
    # keys without the "robot0:" prefix, a single dict, a DexGraspNet record
    bare = {k.replace("robot0:", ""): v for k, v in dicts[0].items()}
    torch.testing.assert_close(right.pose_from_qpos(bare), pose[:1], atol=1e-10, rtol=0)
    torch.testing.assert_close(right.pose_from_qpos([{"qpos": dicts[1], "scale": 0.1}]), pose[1:2],
                               atol=1e-10, rtol=0)


def test_qpos_euler_convention(right):
    """WRJR are static 'sxyz' Euler angles: R = Rz Ry Rx (scipy 'xyz', lower case)."""
    d = {n: 0.0 for n in JOINT_NAMES}
    d.update(WRJTx=0.1, WRJTy=-0.2, WRJTz=0.3, WRJRx=0.4, WRJRy=-0.5, WRJRz=2.6)
    pose = right.pose_from_qpos([d])
    R = Rotation.from_euler("xyz", [0.4, -0.5, 2.6]).as_matrix()
    torch.testing.assert_close(pose[0, 3:9], matrix_to_rot6d(torch.tensor(R)), atol=1e-12, rtol=0)
    torch.testing.assert_close(pose[0, :3], torch.tensor([0.1, -0.2, 0.3], dtype=D), atol=0, rtol=0)
    T = right.link_transforms(pose)[0, 0].numpy()  # the palm frame is the root
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 0.3], atol=1e-15)


@pytest.mark.parametrize("key", ["robot0:MFJ2", "WRJTy", "WRJRz", "robot0:THJ0"])
def test_qpos_missing_or_nan_key_names_it(right, key):
    base = right.qpos_from_pose(right.canonical_pose(2))
    bad = [dict(base[0]), dict(base[1])]
    del bad[1][key]
    with pytest.raises(ValueError, match=key):
        right.pose_from_qpos(bad)
    bad = [dict(base[0]), dict(base[1])]
    bad[1][key] = float("nan")
    with pytest.raises(ValueError, match=key):
        right.pose_from_qpos(bad)
    bad[1][key] = "x"
    with pytest.raises(ValueError, match=key):
        right.pose_from_qpos(bad)


# ----------------------------------------------------------------------------------------------
# gradients


def test_surface_point_gradients():
    pose, _, _, _ = random_poses(ShadowHand("right", n_surface_points=8), 2, seed=40)
    pose[:, 3:9] += 0.05  # not exactly orthonormal: Gram-Schmidt is in the graph
    for side in ("right", "left"):
        hand = ShadowHand(side, dtype=D, n_surface_points=48, seed=5)  # a small subset of points
        assert len(set(hand.point_link.tolist())) > 12
        fn = lambda p: hand.surface_points(p)  # noqa: E731
        assert torch.autograd.gradcheck(fn, (pose.clone().requires_grad_(True),), eps=1e-6, atol=1e-7)
        fn = lambda p: hand.link_transforms(p)[..., :3, :]  # noqa: E731
        assert torch.autograd.gradcheck(fn, (pose[:1].clone().requires_grad_(True),), eps=1e-6, atol=1e-7,
                                        fast_mode=True)
    fn = lambda p: mirror_pose(p, torch.tensor([0.3, -0.2, 0.9], dtype=D), torch.tensor([0.01, 0.0, 0.02], dtype=D))  # noqa: E731
    assert torch.autograd.gradcheck(fn, (pose.clone().requires_grad_(True),))


def test_gradients_reach_every_joint(right):
    pose = right.canonical_pose(1).clone()
    pose[0, 9:] = (right.joint_lower + right.joint_upper) / 2
    pose.requires_grad_(True)
    right.surface_points(pose).square().sum().backward()
    assert (pose.grad[0, 9:].abs() > 0).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    cpu = ShadowHand("left", dtype=D, n_surface_points=512)
    gpu = ShadowHand("left", device="cuda", dtype=D, n_surface_points=512)
    assert gpu.local_points.is_cuda and gpu.joint_lower.is_cuda and gpu.faces.is_cuda
    pose, _, _, _ = random_poses(cpu, 4, seed=50)
    pg = pose.cuda().requires_grad_(True)
    out = gpu.surface_points(pg)
    assert out.is_cuda
    torch.testing.assert_close(out.cpu(), cpu.surface_points(pose), atol=1e-12, rtol=0)
    out.sum().backward()
    assert pg.grad is not None and torch.isfinite(pg.grad).all()
    torch.testing.assert_close(gpu.mesh(pose.cuda())[0].cpu(), cpu.mesh(pose)[0], atol=1e-12, rtol=0)
    torch.testing.assert_close(mirror_pose(pose.cuda(), [0, 1.0, 0], [0, 0, 0.1]).cpu(),
                               mirror_pose(pose, [0, 1.0, 0], [0, 0, 0.1]))


# ----------------------------------------------------------------------------------------------
# the MJCF reader on features the hand file barely uses (checked against MuJoCo)

_SYNTH_DEFAULTS = """<mujoco>
  <default>
    <geom type="sphere" size="0.01"/>
    <default class="A">
      <geom type="box" size="0.01 0.02 0.03"/>
      <joint axis="0 1 0" range="-30 45"/>
      <default class="B">
        <geom type="capsule" size="0.005 0.04"/>
      </default>
    </default>
  </default>
</mujoco>"""

_SYNTH = """<mujoco>
  <compiler angle="degree" eulerseq="zyx"/>
  <include file="defaults.xml"/>
  <worldbody>
    <body name="root" childclass="A" pos="0.1 0.2 0.3" euler="10 20 30">
      <joint name="j0"/>
      <geom name="g0" pos="0.01 0 0" axisangle="1 1 0 40"/>
      <body name="b1" pos="0 0 0.05" xyaxes="0 1 0 -1 0 0.3">
        <joint name="j1" class="B" axis="1 0 1" range="-10 10" ref="5"/>
        <geom name="g1" class="B" fromto="0 0 0 0.02 0.03 0.04"/>
        <body name="b2" childclass="B" pos="0.02 0 0" zaxis="0.2 -0.3 1">
          <joint name="j2" type="slide" axis="0 0 1" range="-0.01 0.02"/>
          <geom name="g2" euler="5 -15 25"/>
          <geom name="g3" class="main" pos="0 0.01 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def test_mjcf_reader_against_mujoco(tmp_path):
    mujoco = pytest.importorskip("mujoco")
    from dhagrasp_warp.mjcf import load_mjcf
    from dhagrasp_warp.rotation import quat_to_mat

    (tmp_path / "defaults.xml").write_text(_SYNTH_DEFAULTS)
    (tmp_path / "model.xml").write_text(_SYNTH)
    ours = load_mjcf(str(tmp_path / "model.xml"))
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "model.xml"))
    assert ours.angle == "degree" and ours.eulerseq == "zyx"
    assert [b.name for b in ours.bodies] == ["root", "b1", "b2"]
    for b in ours.bodies:
        mb = model.body(b.name)
        np.testing.assert_allclose(b.pos, mb.pos, atol=1e-12)
        np.testing.assert_allclose(quat_to_mat(b.quat), quat_to_mat(mb.quat), atol=1e-9, err_msg=b.name)
        for j in b.joints:
            mj = model.joint(j.name)
            np.testing.assert_allclose(j.axis, mj.axis, atol=1e-12)
            np.testing.assert_allclose(j.range, mj.range, atol=1e-12)
            assert j.type == mujoco.mjtJoint(int(mj.type[0])).name[len("mjJNT_"):].lower()
            assert j.ref == pytest.approx(float(model.qpos0[mj.qposadr[0]]))
        for g in b.geoms:
            mg = model.geom(g.name)
            assert g.type == mujoco.mjtGeom(int(mg.type[0])).name[len("mjGEOM_"):].lower(), g.name
            np.testing.assert_allclose(g.pos, mg.pos, atol=1e-12, err_msg=g.name)
            np.testing.assert_allclose(quat_to_mat(g.quat), quat_to_mat(mg.quat), atol=1e-9, err_msg=g.name)
            np.testing.assert_allclose(g.size, mg.size[: len(g.size)], atol=1e-12, err_msg=g.name)


@pytest.mark.parametrize("side", ["right", "left"])
def test_point_jacobians_equal_autograd_of_the_link_frames(side):
    """The hinges' axis-times-lever Jacobian (the squeeze's) against torch autograd of the float64 forward
    kinematics, coordinate by coordinate, for world points fixed to each link (the left hand's mirrored tree too)."""
    from dhagrasp_warp.pose import JOINTS, N_JOINTS, PALM

    hand = ShadowHand(side, dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    pose = hand.canonical_pose(4)
    pose[:, :3] += 0.05 * torch.randn(4, 3, generator=g, dtype=torch.float64)
    pose[:, 3:9] += 0.3 * torch.randn(4, 6, generator=g, dtype=torch.float64)
    pose[:, JOINTS] = hand.joint_lower + torch.rand(4, N_JOINTS, generator=g, dtype=torch.float64) * (
        hand.joint_upper - hand.joint_lower)
    R0, t0 = hand.link_frames(pose)
    point = t0 + 0.01 * torch.randn(t0.shape, generator=g, dtype=torch.float64)
    local = ((point - t0)[..., None, :] @ R0)[..., 0, :]
    theta = pose[:, JOINTS].clone().requires_grad_(True)
    R, t = hand.link_frames(torch.cat((pose[:, PALM], theta), 1))
    x = (R @ local[..., None])[..., 0] + t
    ref = torch.zeros(*x.shape, N_JOINTS, dtype=torch.float64)
    for li in range(x.shape[1]):
        for k in range(3):
            ref[:, li, k] = torch.autograd.grad(x[:, li, k].sum(), theta, retain_graph=True)[0]
    J = hand.point_jacobians(pose, point)
    assert J.shape == ref.shape and ref.abs().max() > 0.05
    torch.testing.assert_close(J, ref, atol=1e-12, rtol=0)


@pytest.mark.parametrize("side", ["right", "left"])
def test_warp_kinematics_equal_the_torch_kinematics_in_any_batch(side):
    """float32 poses take the Warp kinematics (one thread a pose, its backward written by hand): transforms and
    their gradient against the torch kinematics in float64 (autograd), and each pose's bits the same alone as in
    a batch of 48 (what torch's batched products do not promise on a GPU)."""
    hand = ShadowHand(side, n_surface_points=64)
    pose, *_ = random_poses(hand, 48, seed=5, margin=0.1)
    pose[:, 3:9] *= torch.linspace(0.5, 2.0, 48, dtype=D)[:, None]   # unnormalised 6D columns: the Gram-Schmidt's gradient
    ref_pose = pose.clone().requires_grad_(True)
    ref = hand.link_transforms(ref_pose)                  # float64: the torch kinematics
    x = pose.float().requires_grad_(True)
    T = hand.link_transforms(x)
    assert T.dtype == torch.float32 and T.shape == ref.shape
    torch.testing.assert_close(T.double(), ref.detach(), atol=2e-6, rtol=0)
    w = torch.randn(ref.shape, generator=torch.Generator().manual_seed(1), dtype=D)
    (ref * w).sum().backward()
    (T * w.float()).sum().backward()
    scale = ref_pose.grad.abs().amax(0)
    assert bool((scale[9:] > 1e-3).all())                  # every joint moves some link
    torch.testing.assert_close(x.grad.double(), ref_pose.grad, atol=1e-5 * float(scale.max()), rtol=0)
    for i in (0, 17, 47):
        xi = pose[i:i + 1].float().requires_grad_(True)
        Ti = hand.link_transforms(xi)
        (Ti * w[i:i + 1].float()).sum().backward()
        assert torch.equal(Ti[0], T[i].detach()) and torch.equal(xi.grad[0], x.grad[i])

"""USD export: re-open the stages with pxr and check them against the hand model's FK, DESIGN.md's
joint limits, Newton's own importer and FK, OpenUSD's validators; bad input writes nothing."""

import warnings

import numpy as np
import pytest
import torch
import trimesh
from pxr import Gf, Usd, UsdGeom, UsdPhysics

from dhagrasp_warp.dataset import DatasetError, atomic_save_npz, write_manifest
from dhagrasp_warp.hand import JOINT_NAMES, ShadowHand, mirror_pose
from dhagrasp_warp.objects import ObjectMesh, write_object
from dhagrasp_warp.scenes import (
    SceneError,
    StageOptions,
    export_dataset,
    export_grasps,
    validate_stage,
    write_trajectory,
    write_validation,
)
from dhagrasp_warp.scenes.__main__ import main

# DESIGN.md's limits (rad), an independent statement of the hand's joint ranges
LIMITS = {"J3": (-0.349, 0.349), "J2": (0.0, 1.571), "J1": (0.0, 1.571), "J0": (0.0, 1.571),
          "LFJ4": (0.0, 0.785), "THJ4": (-1.047, 1.047), "THJ3": (0.0, 1.222), "THJ2": (-0.209, 0.209),
          "THJ1": (-0.524, 0.524), "THJ0": (-1.571, 0.0)}


def _object() -> ObjectMesh:
    """Two boxes (two parts, two connected convex pieces), normalised-size, 0.1 m physical."""
    body = trimesh.creation.box((1.0, 0.6, 0.8))
    lid = trimesh.creation.box((0.4, 0.4, 0.3))
    lid.apply_translation((0.0, 0.0, 0.6))
    vertices = np.concatenate([body.vertices, lid.vertices]) / 1.2
    faces = np.concatenate([body.faces, lid.faces + len(body.vertices)])
    part = np.repeat([0, 1], [len(body.faces), len(lid.faces)])
    return ObjectMesh("twobox", vertices, faces, part, ("body", "lid"), category="box", scale=0.1)


def _poses(n: int, seed: int, hand: ShadowHand) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pose = np.zeros((n, 31))
    pose[:, :3] = rng.normal(size=(n, 3)) * 0.06
    pose[:, 3:9] = rng.normal(size=(n, 6))
    pose[:, 9:] = rng.uniform(hand.joint_lower.numpy(), hand.joint_upper.numpy(), size=(n, 22))
    return pose


@pytest.fixture(scope="module")
def hands():
    return {side: ShadowHand(side, n_surface_points=1, dtype=torch.float64) for side in ("right", "left")}


@pytest.fixture(scope="module")
def grid(tmp_path_factory, hands):
    obj = _object()
    right = _poses(3, 0, hands["right"])
    left = mirror_pose(torch.from_numpy(right), [1.0, 0.0, 0.0]).numpy()
    contact = np.random.default_rng(1).uniform(size=(3, 2, len(obj.vertices)))
    path = export_grasps(tmp_path_factory.mktemp("grid") / "grid.usda", obj, right, left,
                         scale=[0.1, 0.12, 0.08], contact=contact, indices=[4, 7, 9])
    return {"path": path, "obj": obj, "right": right, "left": left, "contact": contact,
            "scale": [0.1, 0.12, 0.08], "cells": ["grasp_0004", "grasp_0007", "grasp_0009"]}


def _world(prim, time=Usd.TimeCode.Default()) -> np.ndarray:
    return np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)).T


def _hand_links(stage, cell: str, side: str, hand: ShadowHand, time=Usd.TimeCode.Default()):
    """Link transforms (L, 4, 4) in the cell (object) frame, in hand.link_names order."""
    offset = np.linalg.inv(_world(stage.GetPrimAtPath(f"/World/Grasps/{cell}"), time))
    base = f"/World/Grasps/{cell}/{side.capitalize()}Hand"
    return np.stack([offset @ _world(stage.GetPrimAtPath(f"{base}/{n.split(':')[1]}"), time)
                     for n in hand.link_names])


def test_stage_layout_metadata_parts_and_contact(grid):
    stage = Usd.Stage.Open(grid["path"])
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Z"
    assert UsdPhysics.GetStageKilogramsPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    obj = grid["obj"]
    colours = set()
    for i, cell in enumerate(grid["cells"]):
        root = f"/World/Grasps/{cell}"
        assert stage.GetPrimAtPath(root).GetCustomDataByKey("grasp_index") == int(cell[-4:])
        for side in ("Right", "Left"):
            hand = stage.GetPrimAtPath(f"{root}/{side}Hand")
            assert hand.HasAPI(UsdPhysics.ArticulationRootAPI)
            bodies = [p for p in hand.GetChildren() if p.HasAPI(UsdPhysics.RigidBodyAPI)]
            assert len(bodies) == 23 and all(p.HasAPI(UsdPhysics.MassAPI) for p in bodies)
            joints = stage.GetPrimAtPath(f"{root}/{side}Hand/joints").GetChildren()
            assert sorted(p.GetTypeName() for p in joints) == ["PhysicsFixedJoint"] + ["PhysicsRevoluteJoint"] * 22
            colours.add(tuple(UsdGeom.Mesh(stage.GetPrimAtPath(f"{root}/{side}Hand/palm/visual"))
                              .GetDisplayColorAttr().Get()[0]))
        body = stage.GetPrimAtPath(f"{root}/Object")
        assert body.HasAPI(UsdPhysics.RigidBodyAPI)
        pieces = [p for p in body.GetChildren() if p.HasAPI(UsdPhysics.CollisionAPI)]
        assert len(pieces) == 2  # the two boxes, each a convex hull collider
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"{root}/Object/visual"))
        points = np.array(mesh.GetPointsAttr().Get()) * grid["scale"][i]
        world = _world(mesh.GetPrim()) @ np.linalg.inv(_world(stage.GetPrimAtPath(root)))
        np.testing.assert_allclose(np.array(mesh.GetPointsAttr().Get()) @ world[:3, :3].T, points, atol=1e-7)
        np.testing.assert_allclose(points, obj.vertices * grid["scale"][i], atol=1e-7)
        subsets = {s.GetPrim().GetName(): np.array(s.GetIndicesAttr().Get())
                   for s in UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.face, "part")}
        assert set(subsets) == {"body", "lid"}
        for k, name in enumerate(obj.part_names):
            np.testing.assert_array_equal(subsets[name], np.flatnonzero(obj.face_part == k))
        pv = UsdGeom.PrimvarsAPI(mesh)
        for k, name in enumerate(("contact_right", "contact_left")):
            np.testing.assert_allclose(pv.GetPrimvar(name).Get(), grid["contact"][i, k], atol=1e-7)
        assert pv.GetPrimvar("displayColor").GetInterpolation() == "vertex"
    assert len(colours) == 2  # right and left coloured apart


def test_link_transforms_and_meshes_match_fk(grid, hands):
    stage = Usd.Stage.Open(grid["path"])
    for i, cell in enumerate(grid["cells"]):
        for side, pose in (("right", grid["right"][i]), ("left", grid["left"][i])):
            hand = hands[side]
            expected = hand.link_transforms(torch.from_numpy(pose)).numpy()
            got = _hand_links(stage, cell, side, hand)
            np.testing.assert_allclose(got, expected, atol=1e-6, rtol=0)
            verts = []
            for n, T in zip(hand.link_names, got):
                p = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(
                    f"/World/Grasps/{cell}/{side.capitalize()}Hand/{n.split(':')[1]}/visual")).GetPointsAttr().Get())
                verts.append(p @ T[:3, :3].T + T[:3, 3])
            np.testing.assert_allclose(np.concatenate(verts), hand.mesh(torch.from_numpy(pose))[0].numpy(), atol=1e-6)
        # the left hand is the right one reflected through x = 0, link by link
        S = np.diag([-1.0, 1.0, 1.0])
        right = _hand_links(stage, cell, "right", hands["right"])
        left = _hand_links(stage, cell, "left", hands["left"])
        np.testing.assert_allclose(left[:, :3, 3], right[:, :3, 3] @ S.T, atol=1e-6)


def test_joint_limits_drives_and_frames(grid):
    stage = Usd.Stage.Open(grid["path"])
    cell = grid["cells"][1]
    for side, pose in (("Right", grid["right"][1]), ("Left", grid["left"][1])):
        for k, name in enumerate(JOINT_NAMES):
            short = name.split(":")[1]
            joint = UsdPhysics.RevoluteJoint(stage.GetPrimAtPath(f"/World/Grasps/{cell}/{side}Hand/joints/{short}"))
            lo, hi = LIMITS.get(short, LIMITS.get(short[2:]))
            assert joint.GetLowerLimitAttr().Get() == pytest.approx(np.degrees(lo), abs=0.06)
            assert joint.GetUpperLimitAttr().Get() == pytest.approx(np.degrees(hi), abs=0.06)
            angle = UsdPhysics.DriveAPI(joint.GetPrim(), "angular").GetTargetPositionAttr().Get()
            assert angle == pytest.approx(np.degrees(pose[9 + k]), abs=1e-4)
            assert joint.GetPrim().GetAttribute("state:angular:physics:position").Get() == pytest.approx(angle)
            # the joint closes: body0 * localPose0 * Rot(axis, angle) == body1 * localPose1
            axis = {"X": (1, 0, 0), "Y": (0, 1, 0), "Z": (0, 0, 1)}[joint.GetAxisAttr().Get()]
            frames = []
            for b in (0, 1):
                body = stage.GetPrimAtPath((joint.GetBody0Rel() if b == 0 else joint.GetBody1Rel()).GetTargets()[0])
                local = np.array(Gf.Matrix4d(Gf.Rotation(joint.GetPrim().GetAttribute(f"physics:localRot{b}").Get()),
                                             Gf.Vec3d(joint.GetPrim().GetAttribute(f"physics:localPos{b}").Get()))).T
                frames.append(_world(body) @ local)
            turn = np.array(Gf.Matrix4d(Gf.Rotation(Gf.Vec3d(*axis), angle), Gf.Vec3d(0.0))).T
            np.testing.assert_allclose(frames[0] @ turn, frames[1], atol=2e-6)


def test_validators_report_no_errors_and_catch_a_broken_stage(grid, tmp_path):
    assert validate_stage(grid["path"]) == []
    broken = tmp_path / "broken.usda"
    stage = Usd.Stage.CreateNew(str(broken))  # no units, no up axis, no default prim
    joint = UsdPhysics.RevoluteJoint.Define(stage, "/joint")
    joint.CreateBody0Rel().SetTargets(["/nowhere"])
    stage.Save()
    assert validate_stage(str(broken))


def test_newton_imports_the_stage_and_its_fk_matches(tmp_path, hands):
    import newton
    from newton.usd import SchemaResolverPhysx

    obj = _object()
    right = _poses(1, 3, hands["right"])[0]
    left = _poses(1, 4, hands["right"])[0]
    path = export_grasps(tmp_path / "one.usda", obj, right, left, scale=0.1, options=StageOptions(friction=0.7))
    builder = newton.ModelBuilder()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. mirrored body transforms, non-schema attributes
        result = builder.add_usd(path, schema_resolvers=[SchemaResolverPhysx()])
    assert builder.body_count == 2 * 23 + 1
    model = builder.finalize(device="cpu")
    state = model.state()
    newton.eval_fk(model, model.joint_q, model.joint_qd, state)  # Newton's FK of the USD joints
    body_q = state.body_q.numpy()
    for side, pose in (("right", right), ("left", left)):
        hand = hands[side]
        expected = hand.link_transforms(torch.from_numpy(pose)).numpy()
        for n, T in zip(hand.link_names, expected):
            b = result["path_body_map"][f"/World/Grasps/grasp_0000/{side.capitalize()}Hand/{n.split(':')[1]}"]
            np.testing.assert_allclose(body_q[b, :3], T[:3, 3], atol=1e-5)
            q = body_q[b, 3:]  # x y z w
            R = np.array(Gf.Matrix3d(Gf.Rotation(Gf.Quatd(float(q[3]), *map(float, q[:3])))).GetTranspose())
            np.testing.assert_allclose(R, T[:3, :3], atol=1e-5)
    # hand shapes never collide with hand shapes, but do with the object
    shapes = result["path_shape_map"]
    pairs = model.shape_collision_filter_pairs
    key = lambda a, b: (min(shapes[a], shapes[b]), max(shapes[a], shapes[b]))  # noqa: E731
    cell = "/World/Grasps/grasp_0000"
    assert key(f"{cell}/RightHand/palm/C_palm0", f"{cell}/LeftHand/ffdistal/C_ffdistal") in pairs
    assert key(f"{cell}/RightHand/palm/C_palm0", f"{cell}/Object/piece_000") not in pairs
    mu = model.shape_material_mu.numpy()
    assert mu[shapes[f"{cell}/Object/piece_001"]] == pytest.approx(0.7)
    assert mu[shapes[f"{cell}/LeftHand/thdistal/C_thdistal"]] == pytest.approx(0.7)
    # object mass = density * volume of its two convex pieces at scale 0.1
    volume = (1.0 * 0.6 * 0.8 + 0.4 * 0.4 * 0.3) / 1.2**3 * 0.1**3
    b = result["path_body_map"][f"{cell}/Object"]
    assert model.body_mass.numpy()[b] == pytest.approx(1000.0 * volume, rel=1e-3)


def test_trajectory_time_samples_follow_fk(tmp_path, hands):
    obj = _object()
    T, K = 4, 2
    right = _poses(T * K, 5, hands["right"]).reshape(T, K, 31)
    left = _poses(T * K, 6, hands["right"]).reshape(T, K, 31)
    path = write_trajectory(tmp_path / "traj.usd", obj, right, left, scale=0.1, pair_index=[11, 3], fps=10)
    stage = Usd.Stage.Open(path)
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (0, T - 1, 10)
    for k, cell in enumerate(("pair_0011", "pair_0003")):
        for side, poses in (("right", right), ("left", left)):
            hand = hands[side]
            for t in range(T):
                expected = hand.link_transforms(torch.from_numpy(poses[t, k])).numpy()
                np.testing.assert_allclose(_hand_links(stage, cell, side, hand, Usd.TimeCode(t)), expected, atol=1e-6)
            final = hand.link_transforms(torch.from_numpy(poses[-1, k])).numpy()
            np.testing.assert_allclose(_hand_links(stage, cell, side, hand), final, atol=1e-6)
    assert validate_stage(path) == []


def test_validation_motion_is_replayed(tmp_path, hands):
    obj = _object()
    right = _poses(1, 7, hands["right"])[0]
    n = 6
    angle = np.linspace(0.0, 4.0, n)  # past a half turn: quaternion signs must stay continuous
    quats = np.stack([np.cos(angle / 2), np.zeros(n), np.sin(angle / 2), np.zeros(n)], axis=1)
    positions = np.stack([np.linspace(0, 0.05, n), np.zeros(n), -0.5 * 9.81 * (np.arange(n) / 60) ** 2], axis=1)
    path = write_validation(tmp_path / "trial.usda", obj, right, None, positions, quats, scale=0.1,
                            gravity=[9.81, 0.0, 0.0], name="trial_px")
    stage = Usd.Stage.Open(path)
    body = stage.GetPrimAtPath("/World/Grasps/trial_px/Object")
    for t in range(n):
        T = _world(body, Usd.TimeCode(t))
        np.testing.assert_allclose(T[:3, 3], positions[t], atol=1e-9)
        c, s = np.cos(angle[t]), np.sin(angle[t])
        np.testing.assert_allclose(T[:3, :3], [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-9)
    orient = UsdGeom.Xformable(body).GetOrderedXformOps()[1].GetAttr()
    q = np.array([list(orient.Get(t).GetImaginary()) + [orient.Get(t).GetReal()] for t in range(n)])
    assert (np.einsum("ti,ti->t", q[1:], q[:-1]) > 0).all()
    palm = _hand_links(stage, "trial_px", "right", hands["right"], Usd.TimeCode(n - 1))[0]
    np.testing.assert_allclose(palm, hands["right"].link_transforms(torch.from_numpy(right)).numpy()[0], atol=1e-6)
    assert not stage.GetPrimAtPath("/World/Grasps/trial_px/LeftHand")
    scene = UsdPhysics.Scene(stage.GetPrimAtPath("/World/PhysicsScene"))
    assert tuple(scene.GetGravityDirectionAttr().Get()) == (1.0, 0.0, 0.0)


@pytest.fixture
def dataset(tmp_path, hands):
    folder = tmp_path / "ds"
    obj = _object()
    (folder / "objects").mkdir(parents=True)
    write_object(obj, folder / "objects" / "twobox.obj")
    right = _poses(3, 8, hands["right"])
    left = mirror_pose(torch.from_numpy(right), [1.0, 0.0, 0.0]).numpy()
    atomic_save_npz(folder / "grasps" / "twobox.npz", right_pose=right, left_pose=left,
                    scale=np.full(3, 0.1), contact=np.zeros((3, len(obj.vertices))))
    T = 3
    atomic_save_npz(folder / "trajectories" / "twobox.npz", right_pose=np.stack([right[[2, 0]]] * T),
                    left_pose=np.stack([left[[2, 0]]] * T), pair_index=np.array([2, 0]))
    write_manifest(folder, {"objects": [{"code": "twobox"}]})
    return folder


def test_cli_exports_grids_trajectories_and_motion(dataset, tmp_path, hands, capsys):
    out = tmp_path / "out"
    assert main(["export", str(dataset), "--object", "twobox", "--grasps", "0:3", "--contact-key", "contact",
                 "--out", str(out / "grid.usda")]) == 0
    stage = Usd.Stage.Open(str(out / "grid.usda"))
    assert [p.GetName() for p in stage.GetPrimAtPath("/World/Grasps").GetChildren()] == \
        ["grasp_0000", "grasp_0001", "grasp_0002"]
    assert main(["export", str(dataset), "--object", "twobox", "--grasps", "2", "--trajectory",
                 "--out", str(out / "traj.usda")]) == 0
    stage = Usd.Stage.Open(str(out / "traj.usda"))
    assert stage.GetPrimAtPath("/World/Grasps/pair_0002") and stage.GetEndTimeCode() == 2
    np.savez(tmp_path / "motion.npz", object_positions=np.zeros((5, 3)), object_quats=np.tile([1.0, 0, 0, 0], (5, 1)))
    assert main(["export", str(dataset), "--object", "twobox", "--grasps", "1", "--motion",
                 str(tmp_path / "motion.npz"), "--out", str(out / "trial.usda")]) == 0
    assert Usd.Stage.Open(str(out / "trial.usda")).GetTimeCodesPerSecond() == 60
    assert main(["check", str(out / "trial.usda")]) == 0


def _bad(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_bad_input_raises_clearly_and_writes_nothing(dataset, tmp_path, hands, capsys):
    out = tmp_path / "bad"
    target = out / "x.usda"
    obj = _object()
    pose = _poses(2, 9, hands["right"])
    _bad(lambda: export_dataset(dataset, target, "twobox", grasps=3), "grasp index 3 outside the 3 grasps")
    _bad(lambda: export_dataset(dataset, target, "twobox", grasps=slice(0, 16)), "range 0:16:1 outside the 3")
    _bad(lambda: export_dataset(dataset, target, "nothing"), "no object 'nothing'")
    _bad(lambda: export_dataset(dataset, target, "twobox", grasps=1, trajectory=True), "no trajectory for grasp 1")
    _bad(lambda: export_dataset(dataset, target, "twobox", contact_key="nope"), "no array 'nope'")
    nan = pose.copy()
    nan[1, 12] = np.nan
    _bad(lambda: export_grasps(target, obj, nan), "NaN")
    _bad(lambda: export_grasps(target, obj, pose[:, :30]), "31")
    _bad(lambda: export_grasps(target, obj, pose, pose[:1]), "left_pose has 1 grasps")
    _bad(lambda: export_grasps(target, obj, pose, contact=np.full((2, 5), 0.5)), "contact map must be")
    _bad(lambda: export_grasps(target, obj, pose, contact=np.full((2, len(obj.vertices)), 2.0)), r"\[0, 1\]")
    _bad(lambda: export_grasps(target, obj, pose, scale=[0.1, -1.0]), "positive")
    _bad(lambda: export_grasps(out / "x.obj", obj, pose), "must end in")
    _bad(lambda: export_grasps(target, obj, pose, options=StageOptions(approximation="hull")), "approximation")
    _bad(lambda: export_grasps(target, obj, pose, indices=[3, 3]), "chosen twice")
    _bad(lambda: write_trajectory(target, obj, pose[None], pose[None], pairs=[5]), "outside the 2 columns")
    _bad(lambda: write_validation(target, obj, pose[0], None, np.zeros((3, 3)), np.zeros((3, 4))), "unit norm")
    assert main(["export", str(dataset), "--object", "twobox", "--grasps", "0:9", "--out", str(target)]) == 2
    assert "outside the 3 grasps" in capsys.readouterr().err
    (dataset / "objects" / "twobox.obj").unlink()
    _bad(lambda: export_dataset(dataset, target, "twobox"), "mesh of object 'twobox' is missing")
    assert not out.exists() or not any(out.iterdir())
    assert issubclass(SceneError, ValueError) and issubclass(DatasetError, ValueError)

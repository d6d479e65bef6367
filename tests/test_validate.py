"""Newton grasp-holding validation: mirrored hand model, pinch trials against MuJoCo C, bad input, report."""

import json

import numpy as np
import pytest
import trimesh

from dhagrasp_warp.sim.hand_model import MIRROR, finger_joint_names, hand_mjcf
from dhagrasp_warp.sim.scene import DIRECTIONS, SimSettings
from dhagrasp_warp.sim.validate import ValidationResult, read_dataset, trial_batch, validate_dataset

HALF = 0.02  # a 4 cm box
PALM_FRONT = 0.0111  # half thickness of the palm collision boxes: the palm's front face is y = -PALM_FRONT
S = np.diag([-1.0, 1.0, 1.0])  # the object's symmetry plane x = 0


def pinch_poses(gap: float, penetration: float = 0.001):
    """Right palm on the box's +x face, left palm (its mirror through x = 0) on the -x face, fingers straight.

    The palm's y axis points along +x (its front, -y, faces the box), fingers up (+z); the box centre
    sits at palm (x, z) = (-0.011, 0.038), clear of the thumb.
    """
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([HALF - penetration + PALM_FRONT + gap, -0.011, -0.038])
    RL, tl = S @ R @ MIRROR, S @ t
    right = np.concatenate([t, R[:, 0], R[:, 1], np.zeros(22)])
    left = np.concatenate([tl, RL[:, 0], RL[:, 1], np.zeros(22)])
    return right, left


def write_dataset(folder, objects: dict, write_meshes: bool = True):
    """A dataset folder: {code: (trimesh, right (N,31), left (N,31) or None, scale (N,))}."""
    (folder / "objects").mkdir(parents=True)
    (folder / "grasps").mkdir()
    entries = []
    for code, (mesh, right, left, scale) in objects.items():
        if write_meshes:
            mesh.export(folder / "objects" / f"{code}.obj")
        arrays = {"right_pose": right, "scale": scale} | ({} if left is None else {"left_pose": left})
        np.savez(folder / "grasps" / f"{code}.npz", **arrays)
        entries.append({"code": code, "mesh": f"objects/{code}.obj"})
    manifest = {"format": "dhagrasp-warp-dataset", "version": 1, "objects": entries}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def test_left_model_is_the_reflection_of_the_right():
    import mujoco

    right = mujoco.MjModel.from_xml_path(str(hand_mjcf("right")))
    left = mujoco.MjModel.from_xml_path(str(hand_mjcf("left")))
    assert right.njnt == left.njnt == 22 and right.ngeom == left.ngeom and right.nbody == left.nbody
    assert [right.joint(j).name for j in range(22)] == finger_joint_names("left") == finger_joint_names()
    np.testing.assert_array_equal(right.jnt_range, left.jnt_range)
    np.testing.assert_array_equal(right.geom_size, left.geom_size)
    assert not np.allclose(right.jnt_axis, left.jnt_axis)  # the axes really are mirrored
    dr, dl = mujoco.MjData(right), mujoco.MjData(left)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(right.jnt_range[:, 0], right.jnt_range[:, 1])
        dr.qpos[:], dl.qpos[:] = q, q  # same angle values
        mujoco.mj_kinematics(right, dr)
        mujoco.mj_kinematics(left, dl)
        np.testing.assert_allclose(dl.geom_xpos, dr.geom_xpos @ MIRROR, atol=1e-12)
        np.testing.assert_allclose(dl.xpos, dr.xpos @ MIRROR, atol=1e-12)
        for g in range(right.ngeom):
            Rr, Rl = dr.geom_xmat[g].reshape(3, 3), dl.geom_xmat[g].reshape(3, 3)
            np.testing.assert_allclose(Rl, MIRROR @ Rr @ MIRROR, atol=1e-12)
    # no forearm, wrist or visual geoms; every geom is a collision primitive
    names = [right.geom(g).name for g in range(right.ngeom)]
    assert all(n.startswith("robot0:C_") for n in names) and "robot0:C_forearm" not in names


@pytest.fixture(scope="module")
def pinch_dataset(tmp_path_factory):
    box = trimesh.creation.box(extents=[2 * HALF] * 3)
    near, far = pinch_poses(0.0), pinch_poses(0.10)
    right = np.stack([near[0], far[0]])
    left = np.stack([near[1], far[1]])
    return write_dataset(tmp_path_factory.mktemp("pinch"), {"box": (box, right, left, np.ones(2))})


FAST = SimSettings(duration=0.25)  # 120 steps of 2.1 ms: long enough to drop 30 cm


@pytest.fixture(scope="module")
def pinch_reference(pinch_dataset):
    """The pinch trials in MuJoCo C (seconds)."""
    return validate_dataset(pinch_dataset, [0.0, 1.0], FAST, backend="mujoco-c")


@pytest.fixture(scope="module")
def pinch_results(pinch_dataset, pinch_reference):
    """The pinch trials in Newton (minutes on a 2-core CPU: Warp compiles the solver) and MuJoCo C."""
    return validate_dataset(pinch_dataset, [0.0, 1.0], FAST, device="cpu"), pinch_reference


def test_pinch_holds_at_friction_one_and_far_hands_drop_in_mujoco_c(pinch_reference):
    """Fast variant of the Newton test below: the same verdicts from the MuJoCo C backend."""
    ours, anchors = pinch_reference.ours, pinch_reference.anchors
    assert ours[0, 1].all() and anchors[0, 1].all()
    assert pinch_reference.displacement[0, 1].max() < 1e-3
    assert not ours[1].any() and (pinch_reference.displacement[1] > 0.05).all()
    tangential = np.abs(DIRECTIONS[:, 0]) == 0
    assert not ours[0, 0, tangential].any()
    assert pinch_reference.success("ours").tolist() == [[False, True], [False, False]]


@pytest.mark.slow
def test_pinch_holds_at_friction_one_and_far_hands_drop(pinch_results):
    newton, _ = pinch_results
    ours, anchors = newton.ours, newton.anchors  # (grasp, friction, direction)
    assert ours[0, 1].all() and anchors[0, 1].all()  # the pinch holds in all six directions at mu = 1
    assert newton.displacement[0, 1].max() < 1e-3
    assert not ours[1].any()  # hands 10 cm away: the object falls in every direction
    assert (newton.displacement[1] > 0.05).all()
    assert newton.success("ours").tolist() == [[False, True], [False, False]]


@pytest.mark.slow
def test_pinch_needs_friction_where_gravity_is_tangential(pinch_results):
    newton, _ = pinch_results
    tangential = np.abs(DIRECTIONS[:, 0]) == 0  # +-y, +-z lie in the palm planes
    assert not newton.ours[0, 0, tangential].any()
    assert (newton.displacement[0, 0, tangential] > 0.05).all()


@pytest.mark.slow
def test_newton_agrees_with_mujoco_c(pinch_results):
    newton, reference = pinch_results
    np.testing.assert_array_equal(newton.ours, reference.ours)
    np.testing.assert_array_equal(newton.anchors, reference.anchors)
    held = newton.displacement < 0.02
    np.testing.assert_allclose(newton.displacement[held], reference.displacement[held], atol=2e-3)
    np.testing.assert_allclose(newton.displacement, reference.displacement, rtol=0.05, atol=0.01)


def test_bad_datasets_raise_clear_errors(tmp_path):
    from dhagrasp_warp.dataset import DatasetError

    box = trimesh.creation.box(extents=[0.04] * 3)
    right, left = pinch_poses(0.0)
    no_mesh = write_dataset(tmp_path / "no_mesh", {"box": (box, right[None], left[None], np.ones(1))},
                            write_meshes=False)
    with pytest.raises(DatasetError, match="mesh of object 'box' is missing"):
        read_dataset(no_mesh)
    empty = write_dataset(tmp_path / "empty", {})
    with pytest.raises(DatasetError, match="no objects"):
        read_dataset(empty)
    no_grasps = write_dataset(tmp_path / "no_grasps", {"box": (box, np.zeros((0, 31)), None, np.ones(0))})
    with pytest.raises(DatasetError, match="no grasps"):
        read_dataset(no_grasps)
    with pytest.raises(DatasetError, match="manifest"):
        read_dataset(tmp_path)
    ok = write_dataset(tmp_path / "ok", {"box": (box, right[None], left[None], np.ones(1))})
    with pytest.raises(ValueError, match="frictions"):
        validate_dataset(ok, [-1.0])
    with pytest.raises(ValueError, match="max_worlds"):
        validate_dataset(ok, [1.0], max_worlds=4)
    with pytest.raises(ValueError, match="unknown solver"):
        SimSettings(solver="physx")
    with pytest.raises(ValueError, match="duration"):
        SimSettings(duration=0.0)
    with pytest.raises(ValueError, match="unknown jacobian"):
        SimSettings(jacobian="banded")
    with pytest.raises(ValueError, match="tolerance"):
        SimSettings(tolerance=0.0)
    with pytest.raises(ValueError, match="ccd_iterations"):
        SimSettings(ccd_iterations=0)


def test_solver_options_reach_both_simulators():
    """The named MuJoCo options are MuJoCo's defaults, and a changed one is what MuJoCo C and mujoco_warp get."""
    from dataclasses import replace

    import mujoco

    from dhagrasp_warp.sim.reference import scene_xml
    from dhagrasp_warp.sim.scene import BatchedScene, TrialBatch, object_geometry

    box = trimesh.creation.box(extents=[0.04, 0.04, 0.04])
    box.apply_translation([0.0, -0.1, 0.1])
    box_geometry = object_geometry(box.vertices, box.faces, 1000.0)

    default = mujoco.MjModel.from_xml_string("<mujoco/>").opt
    s = SimSettings()
    assert (s.tolerance, s.ls_tolerance, s.ccd_iterations) == (default.tolerance, default.ls_tolerance,
                                                                 default.ccd_iterations)
    multi = int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)   # MuJoCo 3.17: multi-point contacts on unless disabled
    assert not mujoco.MjModel.from_xml_string(scene_xml(box_geometry, ("right",), s)).opt.disableflags & multi
    changed = SimSettings(tolerance=1e-6, ls_tolerance=0.02, ccd_iterations=12, jacobian="dense", multiccd=False)
    opt = mujoco.MjModel.from_xml_string(scene_xml(box_geometry, ("right",), changed)).opt
    assert (opt.tolerance, opt.ls_tolerance, opt.ccd_iterations, opt.jacobian) == (1e-6, 0.02, 12,
                                                                                  mujoco.mjtJacobian.mjJAC_DENSE)
    assert opt.disableflags & multi
    pose = np.concatenate([np.zeros(3), [1.0, 0, 0, 0, 1.0, 0], np.zeros(22)])[None]
    trials = TrialBatch(pose, None, np.array([[0.0, 0.0, -1.0]]), np.ones(1))
    solver = BatchedScene(box_geometry, trials, replace(changed, duration=0.01), "cpu").solver
    mjw = solver.mjw_model.opt
    assert mjw.ccd_iterations == 12 and not solver.mjw_model.is_sparse and int(mjw.disableflags) & multi
    assert np.allclose(mjw.tolerance.numpy(), 1e-6) and np.allclose(mjw.ls_tolerance.numpy(), 0.02)
    from dhagrasp_warp.validate import build_parser, settings_from_args   # the command's options name them too

    assert settings_from_args(build_parser().parse_args(["DATA"])) == replace(s, squeeze=0.0)
    assert not settings_from_args(build_parser().parse_args(["DATA", "--single-contact"])).multiccd


def test_trial_order_verdicts_and_report(tmp_path):
    from dhagrasp_warp.sim.report import summary_table, write_report

    right = np.random.default_rng(1).normal(size=(2, 31))
    batch = trial_batch(right, None, [0.5, 1.0])
    assert batch.world_count == 24 and batch.sides == ("right",)
    np.testing.assert_array_equal(batch.right_pose[11], right[0])
    np.testing.assert_array_equal(batch.right_pose[12], right[1])
    np.testing.assert_array_equal(batch.friction[:12], [0.5] * 6 + [1.0] * 6)
    np.testing.assert_array_equal(batch.gravity_dir[6:12], DIRECTIONS)

    shape = (4, 2, 6)
    moved = np.zeros(shape)
    turned = np.zeros(shape)
    contact = np.ones(shape, bool)
    moved[1, 0, 3] = 0.03  # grasp 1 slides 3 cm at mu 0.5 in one direction
    turned[2, :, 0] = 20.0  # grasp 2 spins at both frictions
    contact[3, 1, 5] = False  # grasp 3 loses contact at mu 1
    result = ValidationResult(["a"] * 4, np.arange(4), np.array([0.5, 1.0]), moved, turned, contact, SimSettings(),
                              wall_time=2.0)
    assert result.success("ours").tolist() == [[True, True], [False, True], [False, False], [True, True]]
    assert result.success("anchors").tolist() == [[True, True], [True, True], [True, True], [True, False]]
    table = write_report(result, tmp_path / "out")
    assert table == summary_table(result)
    assert "| 50.00 | 75.00 |" in table and "| 100.00 | 75.00 |" in table
    record = json.loads((tmp_path / "out" / "validation.json").read_text())
    assert record["trials"] == 48 and record["trials_per_s"] == 24.0
    assert record["success_percent"]["ours"] == [50.0, 75.0]
    with np.load(tmp_path / "out" / "trials.npz") as z:
        np.testing.assert_array_equal(z["ours"], result.ours)
    assert (tmp_path / "out" / "success.png").stat().st_size > 1000


def test_report_by_mu_balance(tmp_path):
    """The balance table: each cut-off keeps the grasps whose stored mu_balance is at most it, with the
    verdicts of the same trials; the values are read from the dataset in the result's (code, row) order."""
    from dhagrasp_warp.sim.report import balance_rows, write_report
    from dhagrasp_warp.sim.validate import stored_values, values_of
    from dhagrasp_warp.store.errors import DatasetError

    box = trimesh.creation.box(extents=[0.1] * 3)
    poses = np.zeros((3, 31))
    folder = write_dataset(tmp_path / "ds", {"a": (box, poses, poses, np.ones(3)), "b": (box, poses[:1], poses[:1], np.ones(1))})
    with np.load(folder / "grasps" / "a.npz") as z:
        np.savez(folder / "grasps" / "a.npz", **z, mu_balance=np.array([0.05, np.inf, 0.3], np.float32))
    moved = np.zeros((4, 1, 6))
    moved[2, 0, 0] = 0.05                       # grasp a/2 slides
    result = ValidationResult(["a", "a", "a", "b"], np.array([0, 1, 2, 0]), np.array([0.5]), moved, np.zeros_like(moved),
                              np.ones(moved.shape, bool), SimSettings())
    assert stored_values(folder, "mu_balance") is None                  # b's file has none
    with np.load(folder / "grasps" / "b.npz") as z:
        np.savez(folder / "grasps" / "b.npz", **z, mu_balance=np.array([0.2, 0.3], np.float32))
    with pytest.raises(DatasetError, match="b.npz: mu_balance holds 2 values for 1 grasps"):
        stored_values(folder, "mu_balance")
    with np.load(folder / "grasps" / "b.npz") as z:
        np.savez(folder / "grasps" / "b.npz", **{**z, "mu_balance": np.array([0.2], np.float32)})
    stored = stored_values(folder, "mu_balance")
    sub = ValidationResult(["a", "b", "a"], np.array([2, 0, 0]), np.array([0.5]), moved[[2, 3, 0]],
                           np.zeros((3, 1, 6)), np.ones((3, 1, 6), bool), SimSettings())
    np.testing.assert_allclose(values_of(sub, stored), [0.3, 0.2, 0.05], rtol=1e-6)
    mu = values_of(result, stored)
    rows = {r["max_mu_balance"]: r for r in balance_rows(result, mu, thresholds=(0.1, 0.25, 0.5))}
    assert [rows[t]["grasps"] for t in (0.1, 0.25, 0.5, None)] == [1, 2, 3, 4]
    assert rows[0.25]["ours"] == [100.0] and rows[0.5]["ours"] == [pytest.approx(200 / 3)]
    assert rows[None]["ours"] == [75.0] and rows[0.5]["anchors"] == [100.0]
    with pytest.raises(ValueError, match="one value per grasp"):
        balance_rows(result, mu[:2])
    write_report(result, tmp_path / "out", mu_balance=mu)
    assert "| 0.25 | 2 | 100.0 / 100.0 |" in (tmp_path / "out" / "balance.md").read_text()
    assert (tmp_path / "out" / "balance.png").stat().st_size > 1000
    record = json.loads((tmp_path / "out" / "validation.json").read_text())
    assert record["by_mu_balance"][-1] == {"max_mu_balance": None, "grasps": 4, "ours": [75.0], "anchors": [100.0]}


def test_cli_writes_the_report(pinch_dataset, tmp_path, capsys):
    from dhagrasp_warp.validate import main

    out = tmp_path / "report"
    assert main([str(pinch_dataset), "--backend", "mujoco-c", "--friction", "1.0", "--duration", "0.1",
                 "--out", str(out)]) == 0
    assert "| 50.00 |" in capsys.readouterr().out  # the pinch holds, the far pair drops
    assert {p.name for p in out.iterdir()} == {"trials.npz", "summary.md", "success.png", "validation.json", "parts"}
    assert main([str(tmp_path / "nowhere")]) == 2
    assert "nowhere: no such file or folder" in capsys.readouterr().err
    assert main([str(tmp_path)]) == 2  # a folder, but no dataset
    assert "no manifest.json" in capsys.readouterr().err


def test_squeeze_pushes_a_touching_link_one_millimetre_in():
    import mujoco

    from dhagrasp_warp.sim.reference import MujocoReference
    from dhagrasp_warp.sim.scene import object_geometry
    from dhagrasp_warp.sim.squeeze import squeeze_poses

    # a box 0.5 mm in front (-y) of the straight index fingertip capsule (radius 7.05 mm, palm at identity)
    box = trimesh.creation.box(extents=[0.01, 0.01, 0.01])
    box.apply_translation([0.033, -0.00705 - 0.0005 - 0.005, 0.181])
    geometry = object_geometry(box.vertices, box.faces, 1000.0)
    pose = np.concatenate([np.zeros(3), [1.0, 0, 0, 0, 1.0, 0], np.zeros(22)])[None]  # straight fingers
    squeezed, _ = squeeze_poses(geometry, pose, None, depth=1e-3, reach=1.5e-3)
    changed = np.flatnonzero(np.abs(squeezed[0, 9:] - pose[0, 9:]) > 1e-9)
    assert set(changed) == {1, 2, 3}  # only the index finger flexes (FFJ2, FFJ1, FFJ0)
    assert (squeezed[0, 10:13] > 0).all()

    ref = MujocoReference(geometry, ("right",), SimSettings())
    m, d = ref.model, ref.data
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "right/robot0:C_ffdistal")
    distances = []
    for q in (pose[0, 9:], squeezed[0, 9:]):
        d.qpos[m.jnt_qposadr[ref.hand_joints[0]]] = q
        mujoco.mj_kinematics(m, d)
        distances.append(mujoco.mj_geomDistance(m, d, tip, int(ref.object_geoms[0]), 0.01, np.zeros(6)))
    assert distances[0] == pytest.approx(5e-4, abs=1e-4)  # it really starts 0.5 mm away ...
    assert distances[1] - distances[0] == pytest.approx(-1e-3, abs=1.5e-4)  # ... and ends 0.5 mm inside


@pytest.mark.parametrize("side", ["right", "left"])
def test_simulated_hands_match_the_project_hand_model(side):
    """The generated MJCF, placed by a pose, has the link frames of ``dhagrasp_warp.hand.ShadowHand``."""
    import mujoco
    import torch
    from scipy.spatial.transform import Rotation

    from dhagrasp_warp.hand import ShadowHand

    hand = ShadowHand(side, device="cpu", dtype=torch.float64)
    m = mujoco.MjModel.from_xml_path(str(hand_mjcf(side)))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(2)
    R = Rotation.random(random_state=3).as_matrix()
    q = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1])
    pose = np.concatenate([rng.normal(0, 0.1, 3), R[:, 0], R[:, 1], q])
    m.body_pos[1] = pose[:3]
    m.body_quat[1] = np.roll(Rotation.from_matrix(R).as_quat(), 1)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    X = hand.link_transforms(torch.from_numpy(pose)[None])[0].numpy()
    for k, name in enumerate(hand.link_names):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        np.testing.assert_allclose(X[k, :3, 3], d.xpos[b], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(X[k, :3, :3], d.xmat[b].reshape(3, 3), atol=1e-9, err_msg=name)


QUICK = SimSettings(duration=0.1)  # 96 steps: enough to tell a held box from a falling one


class Killed(Exception):
    pass


def test_validate_resumes_after_a_kill_and_refuses_other_settings(pinch_dataset, tmp_path):
    from dhagrasp_warp.sim.validate import PartStore, run_key

    key = run_key([1.0], QUICK, "mujoco-c", 6, None, "dataset")
    whole = validate_dataset(pinch_dataset, [1.0], QUICK, max_worlds=6, backend="mujoco-c")

    def kill(n):  # the process dies right after its first batch was written
        raise Killed

    with pytest.raises(Killed):
        validate_dataset(pinch_dataset, [1.0], QUICK, max_worlds=6, backend="mujoco-c", progress=kill,
                         parts=PartStore(tmp_path / "parts", key))
    (first,) = [p for p in (tmp_path / "parts").glob("*.npz")]
    assert first.name == "box.0-1.npz"
    stamp = first.stat().st_mtime_ns
    done = []
    again = validate_dataset(pinch_dataset, [1.0], QUICK, max_worlds=6, backend="mujoco-c", progress=done.append,
                             parts=PartStore(tmp_path / "parts", key))
    assert first.stat().st_mtime_ns == stamp and len(list((tmp_path / "parts").glob("*.npz"))) == 2
    np.testing.assert_array_equal(again.displacement, whole.displacement)
    np.testing.assert_array_equal(again.contact, whole.contact)
    other = run_key([1.0], SimSettings(duration=0.2), "mujoco-c", 6, None, "dataset")
    with pytest.raises(ValueError, match="other settings.*--force"):
        PartStore(tmp_path / "parts", other)
    PartStore(tmp_path / "parts", other, force=True)
    assert not list((tmp_path / "parts").glob("*.npz"))


def test_recorded_motion_is_exported_by_scenes(pinch_dataset, tmp_path):
    from dhagrasp_warp.scenes.__main__ import main as scenes_main

    result = validate_dataset(pinch_dataset, [1.0], QUICK, backend="mujoco-c", record=7, motion_dir=tmp_path / "motion")
    files = sorted(p.name for p in (tmp_path / "motion").iterdir())
    assert files == sorted([f"box-0-1-{d}.npz" for d in ("+x", "-x", "+y", "-y", "+z", "-z")] + ["box-1-1-+x.npz"])
    with np.load(tmp_path / "motion" / "box-1-1-+x.npz") as z:
        pos, quat = z["object_positions"], z["object_quats"]
        assert pos.shape == (7, 3) and quat.shape == (7, 4) and float(z["fps"]) == 60.0
        np.testing.assert_array_equal(z["gravity"], [9.81, 0, 0])
    np.testing.assert_allclose(pos[0], 0, atol=1e-12)
    np.testing.assert_allclose(quat[0], [1, 0, 0, 0], atol=1e-12)
    assert np.linalg.norm(pos[-1]) == pytest.approx(result.displacement[1, 0, 0], abs=1e-9)  # the far pair falls
    out = tmp_path / "trial.usda"
    assert scenes_main(["export", str(pinch_dataset), "--object", "box", "--grasps", "1", "--motion",
                        str(tmp_path / "motion" / "box-1-1-+x.npz"), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000


def test_stored_squeeze_is_the_drive_target_and_drive_limits_reach_both_backends(tmp_path):
    import mujoco

    from dhagrasp_warp.sim.hand_model import actuator_force_limits
    from dhagrasp_warp.sim.reference import MujocoReference
    from dhagrasp_warp.sim.scene import object_geometry
    from dhagrasp_warp.sim.validate import GraspSet, drive_targets

    right, left = pinch_poses(0.0)
    rs, ls = right.copy(), left.copy()
    rs[9:] += 0.01
    ls[9:] += 0.02
    box = trimesh.creation.box(extents=[0.04] * 3)
    gs = GraspSet("box", box.vertices, box.faces, right[None], left[None], np.ones(1), rs[None], ls[None])
    r, l, rt, lt = drive_targets(gs, SimSettings())
    np.testing.assert_array_equal(r[0], right)  # start at the grasp ...
    np.testing.assert_array_equal(rt[0], rs[9:])  # ... drive to the squeeze
    np.testing.assert_array_equal(lt[0], ls[9:])
    assert drive_targets(gs, SimSettings(stored_squeeze=False))[2] is None
    batch = trial_batch(r, l, [1.0], rt, lt)
    np.testing.assert_array_equal(batch.right_target[5], rs[9:])
    np.testing.assert_array_equal(batch.right_pose[5], right)

    limits = actuator_force_limits()
    assert limits.shape == (22,) and 0.7 <= limits[:17].min() and limits[:17].max() <= 0.9
    geometry = object_geometry(box.vertices, box.faces, 1000.0)
    m = MujocoReference(geometry, ("right", "left"), SimSettings(drive_limit="actuator")).model
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], np.tile(limits, 2))
    assert m.actuator_forcelimited.all()
    assert not MujocoReference(geometry, ("right",), SimSettings()).model.actuator_forcelimited.any()
    with pytest.raises(ValueError, match="drive limit"):
        SimSettings(drive_limit="soft")


@pytest.mark.slow
def test_newton_takes_the_actuator_limits():
    from dhagrasp_warp.sim.hand_model import actuator_force_limits
    from dhagrasp_warp.sim.scene import _hand_builder

    b = _hand_builder("right", SimSettings(drive_limit="actuator"))
    names = finger_joint_names()
    got = {b.joint_label[j].split("/")[-1]: b.joint_effort_limit[b.joint_qd_start[j]] for j in range(b.joint_count)
           if b.joint_label[j].split("/")[-1] in names}
    np.testing.assert_allclose([got[n] for n in names], actuator_force_limits())


def test_sources_baseline_rows(pinch_dataset, tmp_path, capsys):
    from dhagrasp_warp.sim.validate import source_sets
    from dhagrasp_warp.validate import main

    box = trimesh.creation.box(extents=[2 * HALF] * 3)
    near, far = pinch_poses(0.0), pinch_poses(0.10)
    sources = write_dataset(tmp_path / "sources", {"box": (box, np.stack([far[0], near[0]]), None, np.ones(2))})
    pairs = write_dataset(tmp_path / "pairs", {"box": (box, np.stack([near[0]] * 3), np.stack([near[1]] * 3),
                                                       np.ones(3))})
    with np.load(pairs / "grasps" / "box.npz") as z:
        arrays = dict(z)
    np.savez(pairs / "grasps" / "box.npz", **arrays, right_source=np.array([1, 1, 0]))
    manifest = json.loads((pairs / "manifest.json").read_text())
    manifest["objects"][0]["source"] = str(sources)
    (pairs / "manifest.json").write_text(json.dumps(manifest))
    (gs,) = source_sets(pairs)
    assert gs.left_pose is None and gs.file_rows().tolist() == [0, 1]
    np.testing.assert_array_equal(gs.right_pose, [far[0], near[0]])
    out = tmp_path / "report"
    assert main([str(pairs), "--backend", "mujoco-c", "--friction", "1.0", "--duration", "0.1", "--sources",
                 "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "| dual-hand, anchors (contact remains) | 100.00 |" in table
    assert "| single-hand sources, ours" in table and "single-hand sources: 2 grasps" in table
    assert (out / "sources-trials.npz").is_file() and (out / "parts-sources").is_dir()
    # recorded relative to the folder SymOpt ran in (beside the dataset), validated from elsewhere
    manifest["objects"][0]["source"] = "sources"
    (pairs / "manifest.json").write_text(json.dumps(manifest))
    assert source_sets(pairs)[0].file_rows().tolist() == [0, 1]
    manifest["objects"][0]["source"] = "gone"      # nowhere: one line and exit 2 before any trial runs
    (pairs / "manifest.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert main([str(pairs), "--backend", "mujoco-c", "--sources", "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr()
    assert "the sources of box ('gone')" in err.err and "validating" not in err.err + err.out


@pytest.mark.slow
def test_newton_records_the_same_motion_as_it_ends(pinch_dataset, tmp_path):
    from dhagrasp_warp.sim.backends import get_backend
    from dhagrasp_warp.sim.scene import object_geometry

    (gs,) = read_dataset(pinch_dataset)
    settings = SimSettings(duration=0.05)
    geometry = object_geometry(gs.vertices, gs.faces, settings.density)
    trials = trial_batch(gs.right_pose, gs.left_pose, [1.0])
    out = get_backend("newton").simulate(geometry, trials, settings, "cpu", record=[0, 7])
    assert sorted(out.motion) == [0, 7] and out.motion[7].shape == (4, 7)  # start + 3 frames
    np.testing.assert_allclose(out.motion[7][-1], out.poses[7], atol=1e-6)
    np.testing.assert_allclose(out.motion[0][0], [0, 0, 0, 0, 0, 0, 1], atol=1e-6)


def test_mujoco_c_over_several_processes_equals_one(pinch_dataset):
    """The MuJoCo C backend shares the worlds out over worker processes; each trial starts from a
    reset state, so the outcome is bit-identical to one process."""
    from dhagrasp_warp.sim.backends import MujocoCBackend
    from dhagrasp_warp.sim.scene import object_geometry
    from dhagrasp_warp.sim.validate import read_dataset, trial_batch

    gs = read_dataset(pinch_dataset)[0]
    trials = trial_batch(gs.right_pose, gs.left_pose, [0.5, 1.0])   # 2 grasps x 2 frictions x 6 directions
    geometry = object_geometry(gs.vertices * gs.scale[0], gs.faces, QUICK.density)
    one = MujocoCBackend(workers=1).simulate(geometry, trials, QUICK, record=(0, 23))
    two = MujocoCBackend(workers=2).simulate(geometry, trials, QUICK, record=(0, 23))
    np.testing.assert_array_equal(one.poses, two.poses)
    np.testing.assert_array_equal(one.contact, two.contact)
    assert sorted(two.motion) == [0, 23]
    for w in (0, 23):
        np.testing.assert_array_equal(one.motion[w], two.motion[w])


@pytest.mark.skipif(not __import__("warp").is_cuda_available(), reason="needs CUDA")
def test_cuda_graph_replays_continue_the_odd_step(pinch_dataset):
    """With an odd step count the eager step comes first and the captured pairs go on from the state it wrote:
    the replayed run ends where stepping eagerly ends (GPU rounding aside)."""
    from dataclasses import replace

    from dhagrasp_warp.sim.backends import get_backend
    from dhagrasp_warp.sim.scene import object_geometry

    (gs,) = read_dataset(pinch_dataset)
    settings = SimSettings(duration=0.05)   # 48 steps: one step more makes it odd
    settings = replace(settings, duration=settings.duration + settings.dt)
    assert settings.steps % 2 == 1
    geometry = object_geometry(gs.vertices, gs.faces, settings.density)
    trials = trial_batch(gs.right_pose, gs.left_pose, [1.0])
    graph = get_backend("newton").simulate(geometry, trials, settings, "cuda:0")
    eager = get_backend("newton").simulate(geometry, trials, replace(settings, cuda_graph=False), "cuda:0")
    np.testing.assert_allclose(graph.poses, eager.poses, atol=1e-5)

"""The browser viewer: scene data from a tiny dual-hand dataset, and the page in headless Chromium."""

import os
import shutil
import signal
import socket
import subprocess
import time

import numpy as np
import pytest
import torch

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _hue_pixels(png, rgb, tol_deg=12.0) -> int:
    """Pixels of ``png`` whose hue lies within ``tol_deg`` of ``rgb``'s (saturated, not dark): the
    browser's lighting and tone mapping change brightness and saturation, hue survives."""
    import matplotlib.image as mi
    from matplotlib.colors import rgb_to_hsv

    hsv = rgb_to_hsv(mi.imread(png)[..., :3])
    h = rgb_to_hsv(np.array(rgb, float) / 255.0)[0]
    d = np.abs(hsv[..., 0] - h)
    d = np.minimum(d, 1 - d)
    return int(((d < tol_deg / 360) & (hsv[..., 1] > 0.12) & (hsv[..., 2] > 0.2)).sum())


@pytest.fixture(scope="module")
def dual_dataset(tmp_path_factory):
    """Two grasps on the demo bottle (hands facing it from both sides), a 3-step SymOpt trajectory of
    grasp 1, a validation folder with trials.npz and one recorded trial of grasp 1."""
    from dhagrasp_warp.dataset import atomic_save_npz, write_manifest
    from dhagrasp_warp.demo import SYMMETRY_AXIS, demo_object
    from dhagrasp_warp.hand import ShadowHand, mirror_pose
    from dhagrasp_warp.objects import write_object
    from dhagrasp_warp.render import default_pose

    root = tmp_path_factory.mktemp("view")
    out = root / "ds"
    obj = demo_object("demo-bottle-000")
    axis = SYMMETRY_AXIS.get(obj.category, 0)
    physical = obj.scaled(obj.scale)
    right = default_pose(physical, ShadowHand("right"), axis).to(torch.float32)
    centre = 0.5 * (physical.vertices.max(0) + physical.vertices.min(0))
    left = mirror_pose(right, np.eye(3)[axis], centre)
    rp, lp = torch.stack([right, right]).numpy(), torch.stack([left, left]).numpy()
    code = obj.code
    write_object(obj, out / "objects" / f"{code}.obj")
    atomic_save_npz(out / "grasps" / f"{code}.npz", right_pose=rp, left_pose=lp,
                    scale=np.full(2, obj.scale, np.float32), E_pen=np.array([0.25, 0.5]),
                    q1=np.array([0.01, 0.02]))
    write_manifest(out, {"kind": "dual-hand", "generator": "test",
                         "objects": [{"code": code, "mesh": f"objects/{code}.obj", "grasps": 2}]})
    steps = np.linspace(0, 1, 3)[:, None, None]
    atomic_save_npz(out / "trajectories" / f"{code}.npz", right_pose=np.broadcast_to(rp[None], (3, 2, 31)) + 0 * steps,
                    left_pose=np.broadcast_to(lp[None], (3, 2, 31)).copy(), pair_index=np.array([1, 0]))
    val = root / "validation"
    ours = np.ones((2, 2, 6), bool)
    ours[1, 0, 2] = False
    atomic_save_npz(val / "trials.npz", codes=np.array([code, code]), grasp_index=np.array([0, 1]),
                    frictions=np.array([0.5, 1.0]), directions=np.array([f"d{k}" for k in range(6)]),
                    ours=ours, anchors=np.ones((2, 2, 6), bool))
    t = np.linspace(0, 1, 5)
    angle = 0.3 * t  # turning about z by up to 0.3 rad, falling 1 cm
    atomic_save_npz(val / "motion" / "trial.npz", object_positions=np.stack([0 * t, 0 * t, -0.01 * t], 1) + 0.1,
                    object_quats=np.stack([np.cos(angle / 2), 0 * t, 0 * t, np.sin(angle / 2)], 1),
                    code=np.array(code), grasp_index=np.array(1), friction=np.array(0.5), direction=np.array("-z"))
    return out, val, code


def test_scene_reads_grasps_verdicts_and_recordings(dual_dataset):
    from scipy.spatial.transform import Rotation

    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.view.scene import HAND_RGB, ViewData

    folder, val, code = dual_dataset
    data = ViewData(folder, val)
    assert data.codes == [code] and data.count(code) == 2
    numbers = data.numbers(code, 1)
    assert numbers["E_pen"] == 0.5 and numbers["q1"] == 0.02
    assert numbers["valid ours mu=0.5"] == "fail (d2)" and numbers["valid ours mu=1"] == "pass"
    pieces = data.hand_meshes(data.poses(code, 0))
    assert [p.rgb for p in pieces] == [HAND_RGB["right"], HAND_RGB["left"]]
    verts, _ = ShadowHand("left").mesh(torch.as_tensor(data.poses(code, 0)["left"])[None])
    np.testing.assert_allclose(pieces[1].vertices, verts[0].numpy(), atol=1e-6)
    parts = data.object_parts(code, 0)
    assert sum(len(p.faces) for p in parts) == len(data.object(code).faces)
    traj = data.trajectory(code, 1)
    assert traj["right"].shape == (3, 31) and data.trajectory(code, 0)["left"].shape == (3, 31)
    [motion] = data.motions(code, 1)
    assert data.motions(code, 0) == [] and motion.friction == 0.5 and motion.direction == "-z"
    rot, shift = motion.relative(4)
    np.testing.assert_allclose(rot, Rotation.from_euler("z", 0.3).as_matrix(), atol=1e-12)
    p0 = motion.positions[0]
    np.testing.assert_allclose(rot @ p0 + shift, motion.positions[4], atol=1e-12)


def test_cli_rejects_a_missing_dataset(tmp_path, capsys):
    from dhagrasp_warp.view.__main__ import main

    with pytest.raises(SystemExit) as e:
        main([str(tmp_path / "nothing")])
    assert e.value.code == 2 and "no manifest.json" in capsys.readouterr().err


def test_page_logic_plays_back_the_recordings(dual_dataset):
    """The page's controls without a browser: grasp slider, SymOpt steps, a trial's frames."""
    from dhagrasp_warp.view.app import serve
    from dhagrasp_warp.view.scene import matrix_quat

    folder, val, code = dual_dataset
    server, viewer = serve(folder, val, port=_free_port())
    try:
        assert viewer.trial_pick.options == ("none",) and viewer.traj_step.max == 2  # grasp 0: SymOpt recorded
        viewer.grasp.value = 1
        viewer.show_grasp()
        assert "fail (d2)" in viewer.info.content and not viewer.traj_play.disabled
        [title] = viewer.trial_pick.options[1:]
        viewer.trial_pick.value = title
        viewer.select_trial()
        assert viewer.trial_time.max == 4 and not viewer.trial_play.disabled
        viewer.trial_time.value = 4
        viewer.show_frame()
        rot, shift = viewer.trials[title].relative(4)
        np.testing.assert_allclose(viewer.object_frame.position, shift, atol=1e-6)
        np.testing.assert_allclose(viewer.object_frame.wxyz, matrix_quat(rot), atol=1e-6)
        viewer.traj_step.value = 2
        viewer.show_step()
    finally:
        server.stop()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (apt-get install -y chromium, "
                                              "or .ci/install-chromium)")
def test_page_shows_both_hands_in_chromium(dual_dataset, tmp_path):
    import sys

    from dhagrasp_warp.view.scene import HAND_RGB, PART_RGB

    folder, val, _ = dual_dataset
    port = _free_port()
    log = tmp_path / "viewer.log"
    with open(log, "w") as out:  # a file, not a pipe: a full pipe would stall the server
        server = subprocess.Popen([sys.executable, "-m", "dhagrasp_warp.view", str(folder), "--validation", str(val),
                                   "--port", str(port)], stdout=out, stderr=subprocess.STDOUT)
    png = tmp_path / "page.png"
    try:
        deadline = time.monotonic() + 120
        while "viewer of" not in log.read_text():  # the URL line comes once the page is up
            assert server.poll() is None and time.monotonic() < deadline, f"viewer did not start: {log.read_text()}"
            time.sleep(0.2)
        shot = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={png}", "--window-size=1024,768",
                "--virtual-time-budget=10000", "--enable-unsafe-swiftshader", f"http://127.0.0.1:{port}"]
        seen = {}
        for _ in range(3):  # headless Chromium's virtual-time screenshot now and then hangs or comes early: retry
            browser = subprocess.Popen(shot, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
            try:
                browser.wait(timeout=90)
            except subprocess.TimeoutExpired:
                os.killpg(browser.pid, signal.SIGKILL)
                browser.wait()
                continue
            seen = {name: _hue_pixels(png, rgb) for name, rgb in (("right hand", HAND_RGB["right"]),
                                                                 ("left hand", HAND_RGB["left"]),
                                                                 ("object", PART_RGB[0]))}
            if min(seen.values()) > 2000:
                break
    finally:
        server.kill()
        server.wait()
    assert seen, "Chromium never finished its screenshot"
    for name, pixels in seen.items():
        assert pixels > 2000, f"{name} not visible in the screenshot ({pixels} pixels of its hue)"

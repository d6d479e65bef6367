"""The grasp renderer: palm conventions against the hand model, the default pose, PNG output."""

import numpy as np
import pytest
import torch
import trimesh
from matplotlib.colors import to_rgb
from matplotlib.image import imread

from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.hand import JOINT_NAMES, ShadowHand, mirror_pose
from dhagrasp_warp.objects import write_object
from dhagrasp_warp.render import (
    HAND_COLOURS,
    PALM_CENTRE,
    PALM_NORMAL,
    PART_COLOURS,
    default_pose,
    main,
    render_grasp,
)
from dhagrasp_warp.rotation import rot6d_to_matrix


@pytest.fixture(scope="module")
def hands():
    return ShadowHand(side="right"), ShadowHand(side="left")


def test_palm_constants_match_the_hand(hands):
    right = hands[0]
    pose = right.canonical_pose(2)
    for finger in ("FF", "MF", "RF"):
        for joint in ("J2", "J1"):
            pose[1, 9 + JOINT_NAMES.index(f"robot0:{finger}{joint}")] = 1.2
    pose[1, 9 + JOINT_NAMES.index("robot0:LFJ2")] = 1.2
    T = right.link_transforms(pose)
    for finger in ("ff", "mf", "rf", "lf"):
        k = right.link_names.index(f"robot0:{finger}distal")
        move = (T[1, k, :3, 3] - T[0, k, :3, 3]).numpy()
        assert move @ PALM_NORMAL > 0.6 * np.linalg.norm(move), finger  # fingers curl palm-wards
    palm = trimesh.Trimesh(*right.link_meshes[right.link_names.index("robot0:palm")], process=False)
    _, distance, _ = trimesh.proximity.closest_point(palm, PALM_CENTRE[None])
    assert distance[0] < 0.001  # on the palm's surface...
    assert PALM_CENTRE @ PALM_NORMAL > 0.005  # ...on its inner face, not the back of the hand


def test_default_pose_faces_the_object_from_a_few_centimetres(hands):
    right = hands[0]
    for name, axis in (("bottle", 0), ("hammer", 1)):
        obj = demo_object(name)
        pose = default_pose(obj, right, axis=axis)
        assert pose.shape == (31,)
        assert (pose[9:] >= right.joint_lower).all() and (pose[9:] <= right.joint_upper).all()
        rotation = rot6d_to_matrix(pose[None, 3:9])[0].double().numpy()
        np.testing.assert_allclose(rotation @ PALM_NORMAL, -np.eye(3)[axis], atol=1e-6)
        verts = right.mesh(pose[None])[0][0].detach().double().numpy()
        gap = verts[:, axis].min() - (obj.vertices * obj.scale)[:, axis].max()
        assert 0.005 < gap < 0.06, (name, gap)  # near, on the +axis side, not touching


def _colour_pixels(image, colour, tol=0.06):
    """Pixels whose chromaticity (rgb / max) matches ``colour`` (shading scales brightness)."""
    rgb = image[..., :3]
    peak = rgb.max(axis=-1, keepdims=True)
    want = np.array(to_rgb(colour))
    chroma = np.where(peak > 0.2, rgb / np.maximum(peak, 1e-6), -1.0)
    return int((np.abs(chroma - want / want.max()).max(axis=-1) < tol).sum())


def test_render_grasp_writes_a_png_with_object_parts_and_both_hands(tmp_path, hands):
    right, left = hands
    obj = demo_object("bottle")
    pose = default_pose(obj, right, axis=0)
    path = tmp_path / "grasp.png"
    out = render_grasp(obj, [(right, pose), (left, mirror_pose(pose, [1.0, 0, 0]))], path,
                       title="test", size=(480, 240))
    assert out == str(path) and path.stat().st_size > 1000
    image = imread(path)
    assert image.shape == (240, 480, 4)
    for colour in (PART_COLOURS[0], PART_COLOURS[1], HAND_COLOURS["right"], HAND_COLOURS["left"]):
        assert _colour_pixels(image, colour) > 50, colour
    assert (image[..., :3] > 0.99).all(axis=-1).mean() > 0.3  # mostly white background


def test_object_only_render_has_no_hand_colours(tmp_path):
    path = tmp_path / "object.png"
    render_grasp(demo_object("knife"), [], path, size=(300, 200))
    image = imread(path)
    assert image.shape == (200, 300, 4)
    assert _colour_pixels(image, PART_COLOURS[0]) > 20
    assert _colour_pixels(image, HAND_COLOURS["right"]) == 0


def test_cli_with_only_out(tmp_path):
    path = tmp_path / "demo.png"
    main(["--out", str(path)])
    image = imread(path)
    assert image.shape == (700, 1400, 4)
    assert _colour_pixels(image, HAND_COLOURS["left"]) > 100


def test_cli_with_pose_file_and_mesh_path(tmp_path, hands, capsys):
    right = hands[0]
    obj = demo_object("lock", variant=1)
    mesh = write_object(obj, tmp_path / f"{obj.code}.obj")
    pose = default_pose(obj, right, axis=0).double()
    far = pose.clone()
    far[0] += 1.0  # grasp 0 is one metre away: drawing it would shrink the object to a dot
    grasps = tmp_path / "grasps.npz"
    np.savez(grasps, right_pose=torch.stack([far, pose]).numpy(), scale=np.array([0.3, obj.scale]))
    path = tmp_path / "from_file.png"
    main(["--object", mesh, "--pose-npz", str(grasps), "--index", "1", "--out", str(path)])
    image = imread(path)
    assert image.shape == (700, 1400, 4)
    assert _colour_pixels(image, HAND_COLOURS["right"]) > 100
    assert _colour_pixels(image, HAND_COLOURS["left"]) == 0  # single-hand file
    assert _colour_pixels(image, PART_COLOURS[0]) > 100
    assert main(["--object", mesh, "--pose-npz", str(grasps), "--index", "2", "--out", str(path)]) == 2
    assert "index 2 out of range" in capsys.readouterr().err

"""The pose layout (dhagrasp_warp.pose): one definition, the slices tile the pose and the pair."""

import numpy as np
import pytest
import torch

from dhagrasp_warp import pose
from dhagrasp_warp.hand import JOINT_NAMES
from dhagrasp_warp.store import layout


def test_slices_tile_the_pose_and_the_pair():
    idx = np.arange(pose.PAIR_DIM)
    single = np.concatenate([idx[pose.TRANSLATION], idx[pose.ROT6D], idx[pose.JOINTS]])
    assert single.tolist() == list(range(pose.POSE_DIM)) and pose.POSE_DIM == 31
    assert idx[pose.PALM].tolist() == list(range(9)) and len(JOINT_NAMES) == pose.N_JOINTS
    assert np.concatenate([idx[pose.RIGHT], idx[pose.LEFT]]).tolist() == list(range(62))
    assert idx[pose.RIGHT][pose.JOINTS].tolist() == idx[pose.RIGHT_JOINTS].tolist()
    assert idx[pose.LEFT][pose.JOINTS].tolist() == idx[pose.LEFT_JOINTS].tolist() == list(range(40, 62))
    assert layout.POSE_DIM is pose.POSE_DIM


@pytest.mark.parametrize("lib", ["numpy", "torch"])
def test_split_join_round_trip(lib):
    x = np.random.default_rng(0).normal(size=(4, 2, 31))
    x = torch.from_numpy(x) if lib == "torch" else x
    t, r, j = pose.split(x)
    assert tuple(t.shape) == (4, 2, 3) and tuple(r.shape) == (4, 2, 6) and tuple(j.shape) == (4, 2, 22)
    back = pose.join(t, r, j)
    assert type(back) is type(x) and (back == x).all()
    with pytest.raises(ValueError, match="31"):
        pose.split(x[..., :30])
    with pytest.raises(ValueError, match="22"):
        pose.join(t, r, j[..., :21])

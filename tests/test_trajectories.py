"""SymOpt writes the optimisation trajectories that scenes and the viewer play back (issue: scenes read
files nothing wrote)."""

import numpy as np

from dhagrasp_warp.scenes.from_dataset import export_dataset, load_trajectory
from dhagrasp_warp.store.reader import Dataset
from dhagrasp_warp.symopt.core import SymOptConfig
from dhagrasp_warp.symopt.run import demo_sources, run_symopt
from dhagrasp_warp.view.scene import ViewData

CODE = "demo-bottle-000"


def test_symopt_trajectories_are_read_by_scenes_and_the_viewer(tmp_path):
    cfg = SymOptConfig(max_sources=3, hand_points=128, max_steps=30, full_check=False, squeeze_depth=0.0)
    # record all 9 (right, left) pairs of the 3 sources: which of the few kept ones comes first is a tie
    # broken by float32 rounding (the demo bottle is mirror-symmetric: pairs (i, j) and (j, i) are twins)
    run_symopt(demo_sources([CODE]), tmp_path / "ds", cfg, progress=False, record=(5, 9))
    ds = Dataset(tmp_path / "ds")
    grasps = ds.grasps(CODE)
    t = load_trajectory(tmp_path / "ds" / "trajectories" / f"{CODE}.npz")
    T, K, _ = t["right_pose"].shape
    assert 1 <= K <= 9 and T >= 2
    # the last frame of each recorded pair is its stored pose: the trajectory ends where the dataset starts
    for k, row in enumerate(t["pair_index"]):
        np.testing.assert_allclose(t["right_pose"][-1, k], grasps["right_pose"][row], atol=1e-6)
        np.testing.assert_allclose(t["left_pose"][-1, k], grasps["left_pose"][row], atol=1e-6)
    np.testing.assert_array_equal(t["scale"], grasps["scale"][t["pair_index"]])
    out = export_dataset(tmp_path / "ds", tmp_path / "traj.usda", CODE, grasps=int(t["pair_index"][0]), trajectory=True)
    assert (tmp_path / "traj.usda").is_file() and out
    played = ViewData(tmp_path / "ds").trajectory(CODE, int(t["pair_index"][0]))
    assert played["right"].shape == (T, 31)

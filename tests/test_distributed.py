"""Ray scale-out on a local two-worker Ray: same dataset as the single-process run, resume after a lost worker."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import ray
import torch

from dhagrasp_warp.dataset import Dataset, DatasetError
from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.distributed import TaskFailures, init_ray
from dhagrasp_warp.seed import load_demo_seeds
from dhagrasp_warp.sim.distributed import validate_ray
from dhagrasp_warp.symopt import Source, SymOptConfig, run_symopt

CFG = SymOptConfig(hand_points=256, n_object_points=500, max_steps=30, batch_size=64,
                  full_check=False, squeeze_depth=0.0, balance_friction=0.0)   # Ray mechanics; the full check,
# squeeze and balance: test_fidelity, test_squeeze, test_contact_rule
CODES = ("demo-bottle-000", "demo-flashlight-000")
SEEDS = 6  # right-hand seeds per object: 36 pairs each


@pytest.fixture(scope="module")
def local_ray():
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import this test module
    init_ray(num_cpus=2)
    yield
    ray.shutdown()


def _load(code):
    s = load_demo_seeds()[code]
    return demo_object(code), s["right_pose"][:SEEDS], s["scale"][:SEEDS]


def _crash_once(code, marker):
    """The first call kills its worker process outright (no exception, no cleanup); later calls load."""
    if not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)
    return _load(code)


def _sources(crash_code=None, marker=None):
    return [Source(c, (lambda c=c: _crash_once(c, marker) if c == crash_code else _load(c)), "test") for c in CODES]


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """The single-process dataset (one torch thread, like a one-core Ray task)."""
    out = tmp_path_factory.mktemp("local")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run_symopt(_sources(), out, CFG, progress=False)
    finally:
        torch.set_num_threads(threads)
    return Dataset(out)


def _assert_same(a: Dataset, b: Dataset):
    """Same objects, same grasps (any order within an object), same counts."""
    assert sorted(a.codes) == sorted(b.codes) == sorted(CODES)
    for code in CODES:
        ga, gb = a.grasps(code), b.grasps(code)
        assert set(ga) == set(gb)
        oa = np.lexsort((ga["left_source"], ga["right_source"]))
        ob = np.lexsort((gb["left_source"], gb["right_source"]))
        for k in ga:
            np.testing.assert_allclose(ga[k][oa], gb[k][ob], rtol=0, atol=1e-6, err_msg=f"{code} {k}")
        for k in ("sources", "proposals", "discarded", "optimised", "kept"):
            assert a.objects[code][k] == b.objects[code][k], (code, k)
    assert a.manifest["totals"]["kept"] == b.manifest["totals"]["kept"] > 0


def test_ray_matches_single_process_and_resumes_after_lost_worker(local_ray, baseline, tmp_path):
    assert ray.cluster_resources()["CPU"] == 2
    marker = tmp_path / "crashed"
    out = tmp_path / "ray"
    with pytest.raises(TaskFailures) as e:   # no retries: the killed worker's object stays unfinished
        run_symopt(_sources(CODES[1], marker), out, CFG, progress=False, max_retries=0, ray=True)
    assert marker.exists() and list(e.value.failed) == [CODES[1]]
    assert "WorkerCrashedError" in e.value.failed[CODES[1]]
    first = Dataset(out)                     # the finished object was written, with a manifest
    assert first.codes == [CODES[0]]
    done = (out / "grasps" / f"{CODES[0]}.npz").stat().st_mtime_ns
    report = run_symopt(_sources(), out, CFG, progress=False, ray=True)
    assert (out / "grasps" / f"{CODES[0]}.npz").stat().st_mtime_ns == done   # not redone
    assert [o["code"] for o in report.objects] == sorted(CODES)
    assert sorted(p.name for p in (out / "grasps").iterdir()) == sorted(f"{c}.{x}" for c in CODES for x in ("json", "npz"))
    assert not list(out.rglob("*.tmp"))
    _assert_same(baseline, Dataset(out))


def test_stream_groups_on_ray_match_single_process_and_a_lost_group_resumes(local_ray, baseline, tmp_path):
    """--stream-objects with --ray: one task per group of objects; a killed task fails its whole group."""
    marker, out = tmp_path / "crashed", tmp_path / "ray"
    with pytest.raises(TaskFailures) as e:
        run_symopt(_sources(CODES[1], marker), out, CFG, progress=False, max_retries=0, ray=True, stream_objects=2)
    assert sorted(e.value.failed) == sorted(CODES) and not (out / "grasps" / f"{CODES[0]}.npz").exists()
    report = run_symopt(_sources(), out, CFG, progress=False, ray=True, stream_objects=2)
    assert [o["code"] for o in report.objects] == sorted(CODES) and not list(out.rglob("*.tmp"))
    _assert_same(baseline, Dataset(out))


def test_seed_groups_on_ray_match_single_process(local_ray, tmp_path):
    from dhagrasp_warp.seed import SeedConfig, run_seeds

    objects = [demo_object(c) for c in ("demo-lightbulb-000", *CODES)]
    cfg = SeedConfig(batch=2, steps=6, batch_objects=2)   # groups (lightbulb, bottle) and (flashlight)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run_seeds(objects, tmp_path / "local", cfg, progress=False)
    finally:
        torch.set_num_threads(threads)
    run_seeds(objects, tmp_path / "ray", cfg, progress=False, ray=True)
    a, b = Dataset(tmp_path / "local"), Dataset(tmp_path / "ray")
    assert a.codes == b.codes and len(a.codes) == 3
    for code in a.codes:
        ga, gb = a.grasps(code), b.grasps(code)
        assert set(ga) == set(gb)
        for k in ga:
            np.testing.assert_allclose(ga[k], gb[k], rtol=0, atol=1e-6, err_msg=f"{code} {k}")


def test_ray_retries_a_lost_worker(local_ray, baseline, tmp_path):
    marker = tmp_path / "crashed"
    report = run_symopt(_sources(CODES[0], marker), tmp_path / "ray", CFG, progress=False, max_retries=1, ray=True)
    assert marker.exists() and len(report.objects) == 2
    _assert_same(baseline, Dataset(tmp_path / "ray"))


def test_ray_bad_input(local_ray, tmp_path):
    bad = [Source("demo-bottle-000", lambda: (demo_object("demo-bottle-000"), np.full((2, 31), np.nan), [1, 1]), "bad")]
    with pytest.raises(DatasetError, match="demo-bottle-000.*NaN"):
        run_symopt(bad, tmp_path / "a", CFG, progress=False, ray=True)
    report = run_symopt(bad, tmp_path / "b", CFG, progress=False, skip_bad=True, ray=True)
    assert report.objects == [] and "NaN" in report.skipped[0]["reason"]
    assert json.loads((tmp_path / "b" / "manifest.json").read_text())["skipped"][0]["code"] == "demo-bottle-000"
    with pytest.raises(ValueError, match="no GPUs|none"):
        run_symopt(bad, tmp_path / "c", CFG, device="cuda", progress=False, ray=True)
    # a group on Ray with one bad object: refused, or (skip_bad) the bad one listed and the other written
    group = [*bad, Source(CODES[1], lambda: _load(CODES[1]), "test")]
    with pytest.raises(DatasetError, match="demo-bottle-000.*NaN"):
        run_symopt(group, tmp_path / "d", CFG, progress=False, ray=True, stream_objects=2)
    report = run_symopt(group, tmp_path / "e", CFG, progress=False, skip_bad=True, ray=True, stream_objects=2)
    assert [o["code"] for o in report.objects] == [CODES[1]] and report.skipped[0]["code"] == "demo-bottle-000"


def test_ray_validation_matches_and_redoes_only_missing_chunks(local_ray, baseline, tmp_path):
    from dhagrasp_warp.sim.scene import SimSettings
    from dhagrasp_warp.sim.validate import validate_dataset

    fast, frictions = SimSettings(duration=0.1), [0.5, 1.0]
    local = validate_dataset(baseline.folder, frictions, fast, limit=3, backend="mujoco-c")
    result = validate_ray(baseline.folder, tmp_path, frictions, fast, limit=3, backend="mujoco-c", chunk=2,
                          progress=False)
    (parts,) = tmp_path.glob("parts-*")
    files = sorted(parts.iterdir())
    assert [p.name for p in files] == sorted(f"{c}.{a}.npz" for c in CODES for a in (0, 2))
    for r in (local, result):
        assert r.codes == [c for c in baseline.codes for _ in range(3)]
    np.testing.assert_array_equal(result.grasp_index, local.grasp_index)
    np.testing.assert_array_equal(result.contact, local.contact)
    np.testing.assert_allclose(result.displacement, local.displacement, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.rotation_deg, local.rotation_deg, rtol=0, atol=1e-7)
    kept = {p: p.stat().st_mtime_ns for p in files[1:]}
    files[0].unlink()                        # a chunk lost with its worker or driver
    again = validate_ray(baseline.folder, tmp_path, frictions, fast, limit=3, backend="mujoco-c", chunk=2,
                         progress=False)
    assert files[0].is_file() and all(p.stat().st_mtime_ns == t for p, t in kept.items())
    np.testing.assert_array_equal(again.ours, result.ours)


def test_seed_cli_on_ray_matches_single_process(local_ray, tmp_path, capsys):
    from dhagrasp_warp.seed import SeedConfig, main, run_seeds

    inf = float("inf")
    seed_cfg = SeedConfig(batch=3, steps=8, max_pen=inf, max_dis=inf, max_fc=inf, max_spen=inf)  # keep every hand
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run_seeds([demo_object(c) for c in CODES], tmp_path / "local", seed_cfg, progress=False)
    finally:
        torch.set_num_threads(threads)
    keep_all = [a for k in ("pen", "dis", "fc", "spen") for a in (f"--max-{k}", "inf")]
    assert main(["--demo", ",".join(CODES), "--batch", "3", "--steps", "8", *keep_all, "--out", str(tmp_path / "ray"),
                 "--ray"]) == 0
    a, b = Dataset(tmp_path / "local"), Dataset(tmp_path / "ray")
    assert a.codes == b.codes == list(CODES) and b.manifest["device"] == "cpu (Ray tasks)"
    for code in CODES:
        ga, gb = a.grasps(code), b.grasps(code)
        assert set(ga) == set(gb) and len(ga["right_pose"]) == a.objects[code]["grasps"] == 3
        for k in ga:
            np.testing.assert_allclose(ga[k], gb[k], rtol=0, atol=1e-6, err_msg=f"{code} {k}")
        assert a.objects[code]["tried"] == b.objects[code]["tried"] == 3
    assert "demo-bottle-000:" in capsys.readouterr().out


def test_symopt_cli_on_ray(local_ray, tmp_path, capsys):
    from dhagrasp_warp.dataset import atomic_save_npz, write_manifest
    from dhagrasp_warp.objects import write_object
    from dhagrasp_warp.symopt.__main__ import main

    obj, pose, scale = _load(CODES[0])
    write_object(obj, tmp_path / "seeds" / "objects" / f"{CODES[0]}.obj")
    atomic_save_npz(tmp_path / "seeds" / "grasps" / f"{CODES[0]}.npz", right_pose=pose[:2], scale=scale[:2])
    write_manifest(tmp_path / "seeds", {"kind": "single-hand", "objects": [{"code": CODES[0]}]})
    args = ["--grasps", str(tmp_path / "seeds"), "--out", str(tmp_path / "dual"), "--max-steps", "5",
            "--hand-points", "128", "--object-points", "300", "--no-progress", "--ray", "--no-full-check",
            "--squeeze-depth", "0"]
    assert main(args) == 0
    assert "1 objects, 2 sources" in capsys.readouterr().out
    ds = Dataset(tmp_path / "dual")
    assert ds.codes == [CODES[0]] and ds.manifest["objects"][0]["proposals"] == 4
    assert main(args) == 0 and Dataset(tmp_path / "dual").manifest["objects"] == ds.manifest["objects"]  # resumed

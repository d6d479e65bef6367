"""The dataset store: round trips, the output rule, "kept 0", the umask, the object runner, and a fuzz
test (random bytes, truncated files, random shapes) against every reader."""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from dhagrasp_warp.dataset import (Dataset, DatasetError, DatasetWriter, atomic_write_bytes, atomic_write_npz,
                                   atomic_write_text, check_checkpoint, load_grasps, read_npz, write_manifest)
from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.hand import ShadowHand
from dhagrasp_warp.objects import write_object
from dhagrasp_warp.runner import run_objects
from dhagrasp_warp.seed import load_demo_seeds
from dhagrasp_warp.store.bimangrasp import read_bimangrasp
from dhagrasp_warp.store.dexgraspnet import read_dexgraspnet, write_dexgraspnet
from dhagrasp_warp.store.npy import read_npy_list, write_npy_list
from dhagrasp_warp.store.reader import read_manifest

CODE = "demo-bottle-000"


@pytest.fixture(scope="module")
def seeds():
    s = load_demo_seeds()[CODE]
    return demo_object(CODE), s["right_pose"][:4].astype(np.float32), s["scale"][:4].astype(np.float32)


def _writer(folder, config=None, **kw):
    return DatasetWriter(folder, "single-hand", "test", config={"lr": 1.0} if config is None else config, **kw)


def _write(folder, seeds, config=None, kept=4, **kw):
    obj, pose, scale = seeds
    w = _writer(folder, config, **kw)
    w.write(CODE, obj, {"right_pose": pose[:kept], "scale": scale[:kept]},
            {"code": CODE, "mesh": f"objects/{CODE}.obj", "kept": kept})
    w.finish(totals={"kept": kept})
    return w


def _snapshot(folder: Path) -> dict:
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------- round trips and layout

def test_writer_round_trip_and_layout(tmp_path, seeds):
    obj, pose, scale = seeds
    _write(tmp_path / "ds", seeds)
    ds = Dataset(tmp_path / "ds")
    assert ds.codes == [CODE] and ds.manifest["kind"] == "single-hand" and ds.manifest["generator"] == "test"
    assert ds.manifest["config"] == {"lr": 1.0} and ds.manifest["totals"] == {"kept": 4}
    g = ds.grasps(CODE)
    np.testing.assert_array_equal(g["right_pose"], pose)
    np.testing.assert_array_equal(g["scale"], scale)
    back = ds.load_object(CODE)
    np.testing.assert_array_equal(back.vertices, obj.vertices)
    np.testing.assert_array_equal(back.faces, obj.faces)
    names = sorted(str(p.relative_to(tmp_path / "ds")) for p in (tmp_path / "ds").rglob("*") if p.is_file())
    assert names == ["grasps/demo-bottle-000.json", "grasps/demo-bottle-000.npz", "manifest.json",
                     "objects/demo-bottle-000.obj", "objects/demo-bottle-000.parts.json"]


def test_atomic_writes_get_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        atomic_write_bytes(tmp_path / "b.bin", b"x")
        atomic_write_npz(tmp_path / "c.npz", x=np.zeros(2))
    finally:
        os.umask(old)
    for name in ("a.txt", "b.bin", "c.npz"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o640, name
    assert (tmp_path / "a.txt").read_text() == "x" and not list(tmp_path.glob(".*tmp"))


def test_dexgraspnet_file_round_trip(tmp_path, seeds):
    _, pose, scale = seeds
    hand = ShadowHand("right", dtype=torch.float64)
    write_dexgraspnet(tmp_path / "a.npy", hand, pose, scale)
    back, s = read_dexgraspnet(tmp_path / "a.npy", hand, trust_pickle=True)
    np.testing.assert_allclose(s, scale, rtol=1e-7)
    pa = hand.surface_points(torch.as_tensor(pose, dtype=torch.float64))
    pb = hand.surface_points(torch.as_tensor(back, dtype=torch.float64))
    torch.testing.assert_close(pa, pb, atol=1e-6, rtol=0)


# --------------------------------------------------------------------------------- the output rule

def test_output_onto_its_own_input_is_refused(tmp_path, seeds):
    _write(tmp_path / "ds", seeds)
    before = _snapshot(tmp_path / "ds")
    for out in (tmp_path / "ds", tmp_path / "ds" / "sub", tmp_path):
        with pytest.raises(DatasetError, match="input"):
            _writer(out, input_paths=[tmp_path / "ds"])
    assert _snapshot(tmp_path / "ds") == before and not (tmp_path / "ds" / "sub").exists()


def test_output_into_another_dataset_a_file_or_a_foreign_folder_is_refused(tmp_path, seeds):
    _write(tmp_path / "ds", seeds)
    before = _snapshot(tmp_path / "ds")
    with pytest.raises(DatasetError, match="holds another dataset"):
        DatasetWriter(tmp_path / "ds", "dual-hand", "symopt", config={"lr": 1.0})
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="not a folder"):
        _writer(tmp_path / "file")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="holds no dataset"):
        _writer(tmp_path / "docs")
    assert _snapshot(tmp_path / "ds") == before and (tmp_path / "docs" / "notes.txt").read_text() == "mine"


def test_rerun_with_other_settings_needs_force(tmp_path, seeds):
    _write(tmp_path / "ds", seeds, config={"lr": 1.0})
    before = _snapshot(tmp_path / "ds")
    with pytest.raises(DatasetError, match=r"other settings \(lr differ\).*--force"):
        _writer(tmp_path / "ds", config={"lr": 2.0})
    assert _snapshot(tmp_path / "ds") == before
    same = _writer(tmp_path / "ds", config={"lr": 1.0})          # same settings: a resume
    assert same.is_done(CODE)
    forced = _writer(tmp_path / "ds", config={"lr": 2.0}, force=True)
    assert not forced.is_done(CODE)                                # redone with the new settings
    _write(tmp_path / "ds", seeds, config={"lr": 2.0}, kept=2, force=True)
    ds = Dataset(tmp_path / "ds")
    assert ds.manifest["config"] == {"lr": 2.0} and len(ds.grasps(CODE)["right_pose"]) == 2
    stale = [tmp_path / "ds" / p for p in ("grasps/gone.npz", "grasps/gone.json", "objects/gone.obj",
                                           "trajectories/gone.npz")]   # an object the forced rerun does not redo
    for p in stale:
        p.parent.mkdir(exist_ok=True)
        p.write_bytes(b"old")
    (tmp_path / "ds" / "validation").mkdir()
    (tmp_path / "ds" / "validation" / "keep.txt").write_text("not the writer's")
    _writer(tmp_path / "ds", config={"lr": 3.0}, force=True).begin()
    assert not any(p.exists() for p in stale) and (tmp_path / "ds" / "validation" / "keep.txt").is_file()


def test_checkpoint_rule(tmp_path):
    ck = tmp_path / "model.pt"
    check_checkpoint(ck)                                           # nothing there: fine
    ck.write_bytes(b"weights")
    with pytest.raises(DatasetError, match="--resume.*--force"):
        check_checkpoint(ck)
    check_checkpoint(ck, resume=True)
    check_checkpoint(ck, force=True)


def test_training_clis_refuse_to_overwrite_a_checkpoint(tmp_path, capsys):
    from dhagrasp_warp.dir2grasp.__main__ import main as dir2grasp_main
    from dhagrasp_warp.text2dir.__main__ import main as text2dir_main

    ck = tmp_path / "d2g.pt"
    ck.write_bytes(b"weights")
    assert dir2grasp_main(["train", str(tmp_path / "no-data"), "--out", str(ck)]) == 2
    assert "--resume" in capsys.readouterr().err and ck.read_bytes() == b"weights"
    (tmp_path / "t2d").mkdir()
    (tmp_path / "t2d" / "text2dir.pt").write_bytes(b"weights")
    assert text2dir_main(["train", str(tmp_path / "no-data"), "--out", str(tmp_path / "t2d"), "--text-encoder", "hash"]) == 2
    assert "--resume" in capsys.readouterr().err and (tmp_path / "t2d" / "text2dir.pt").read_bytes() == b"weights"


def test_commands_refuse_bad_outputs_before_any_work(tmp_path, seeds, capsys):
    from dhagrasp_warp.labels import main as labels_main
    from dhagrasp_warp.seed import main as seed_main
    from dhagrasp_warp.symopt.__main__ import main as symopt_main
    from dhagrasp_warp.symopt.core import SymOptConfig

    _write(tmp_path / "seeds", seeds)
    before = _snapshot(tmp_path / "seeds")
    assert symopt_main(["--grasps", str(tmp_path / "seeds"), "--out", str(tmp_path / "seeds"), "--no-progress"]) == 2
    assert "is the input" in capsys.readouterr().err
    assert labels_main([str(tmp_path / "seeds"), str(tmp_path / "seeds"), "--quiet"]) == 2   # one line, exit 2
    assert "is the input" in capsys.readouterr().err
    assert _snapshot(tmp_path / "seeds") == before

    dual = tmp_path / "dual"                  # a SymOpt dataset made with --lr 0.5
    write_manifest(dual, {"kind": "dual-hand", "generator": "symopt", "config": SymOptConfig(lr=0.5).to_json(),
                          "objects": []})
    before = _snapshot(dual)
    assert seed_main(["--demo", CODE, "--out", str(dual)]) == 2
    assert "holds another dataset" in capsys.readouterr().err
    assert symopt_main(["--out", str(dual), "--objects", CODE, "--no-progress"]) == 2
    assert "other settings (lr differ)" in capsys.readouterr().err
    assert _snapshot(dual) == before


# ------------------------------------------------------------------------- kept 0 and the runner

@dataclass(frozen=True)
class KeepFirst:
    """A toy pipeline: keeps the first ``n`` seeds of an object; counts its calls in a file."""

    n: int
    calls: str

    def setup(self, device):
        return load_demo_seeds()

    def __call__(self, code, seeds, device, progress):
        with open(self.calls, "a") as f:
            f.write(code + "\n")
        s = seeds[code]
        return demo_object(code), {"right_pose": s["right_pose"][:self.n], "scale": s["scale"][:self.n]}, \
            {"code": code, "mesh": f"objects/{code}.obj", "kept": self.n}


def test_runner_records_kept_0_and_retries_only_on_request(tmp_path):
    calls = tmp_path / "calls.txt"
    job = KeepFirst(0, str(calls))
    codes = [CODE, "demo-pistol-000"]
    w = _writer(tmp_path / "ds", config={"n": 0})
    result = run_objects(codes, job, w, code=str, progress=False)
    assert result.written == codes and w.empty() == codes
    assert all(w.entry(c)["kept"] == 0 for c in codes)                 # recorded, so a resume does not loop
    run_objects(codes, job, _writer(tmp_path / "ds", config={"n": 0}), code=str, progress=False)
    assert calls.read_text().split() == codes                          # not run again
    again = _writer(tmp_path / "ds", config={"n": 0}, retry_empty=True)
    assert again.todo(codes, str) == codes
    run_objects(codes, job, again, code=str, progress=False)
    assert calls.read_text().split() == codes * 2


def test_runner_skips_bad_input_on_request(tmp_path):
    job = KeepFirst(1, str(tmp_path / "calls.txt"))
    with pytest.raises(KeyError):      # not bad input: a real error propagates
        run_objects(["no-such-code"], job, _writer(tmp_path / "a"), code=str, progress=False)

    @dataclass(frozen=True)
    class Bad:
        def setup(self, device):
            return None

        def __call__(self, code, state, device, progress):
            raise DatasetError(f"{code}: bad")

    with pytest.raises(DatasetError, match="x: bad"):
        run_objects(["x"], Bad(), _writer(tmp_path / "b"), code=str, progress=False)
    r = run_objects(["x"], Bad(), _writer(tmp_path / "c"), code=str, progress=False, skip_bad=True)
    assert r.skipped == [{"code": "x", "reason": "x: bad"}] and r.written == []


# ------------------------------------------------------------------------------------------ fuzz

def _valid_npz(path, pose, scale):
    atomic_write_npz(path, right_pose=pose, scale=scale)
    return path.read_bytes()


def _bad_files(rng, valid: bytes, header: bytes):
    """Random bytes (bare and behind a real header), and truncations of a valid file."""
    for n in (0, 1, 7, 100, 5000):
        yield rng.bytes(n)
        yield header + rng.bytes(n)
    for cut in sorted(set(rng.integers(1, len(valid), 12).tolist()) | {len(valid) // 2, len(valid) - 1}):
        yield valid[:cut]
    flipped = bytearray(valid)
    for i in rng.integers(0, len(valid), 20):
        flipped[i] ^= 0xFF
    yield bytes(flipped)


def _only_dataset_errors(read, path):
    try:
        read(path)
    except DatasetError as e:
        assert "\n" not in str(e) and str(path) in str(e)


def test_fuzz_grasp_files(tmp_path, seeds):
    rng = np.random.default_rng(0)
    _, pose, scale = seeds
    valid = _valid_npz(tmp_path / "valid.npz", pose, scale)
    path = tmp_path / "g.npz"
    for data in _bad_files(rng, valid, b"PK\x03\x04"):
        path.write_bytes(data)
        _only_dataset_errors(load_grasps, path)
        _only_dataset_errors(read_npz, path)
        _only_dataset_errors(load_demo_seeds, path)
    shapes = [(), (4,), (4, 30), (4, 31, 1), (0, 31), (3, 31)]
    for shape in shapes:                                   # random shapes and values
        for scale_shape in ((4,), (), (4, 1), (3,)):
            np.savez(path, right_pose=rng.normal(size=shape), scale=rng.uniform(0.05, 0.2, scale_shape))
            _only_dataset_errors(load_grasps, path)
    for bad in (np.nan, np.inf):
        p = pose.copy()
        p[2, 5] = bad
        np.savez(path, right_pose=p, scale=scale)
        with pytest.raises(DatasetError, match="NaN or inf"):
            load_grasps(path)
    for extra in ({"left_pose": pose[:2]}, {"right_pose": pose.astype(str)}, {"scale": -scale},
                  {"scale": np.array(["a"] * 4)}, {"right_pose": pose.astype(np.complex64)}):
        np.savez(path, **{"right_pose": pose, "scale": scale, **extra})
        with pytest.raises(DatasetError):
            load_grasps(path)
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DatasetError, match="obj.npy"):
        read_npz(tmp_path / "obj.npy")
    np.savez(path, right_pose=np.array([{"a": 1}] * 4, dtype=object), scale=scale)   # a pickle inside an npz
    with pytest.raises(DatasetError, match="g.npz"):
        load_grasps(path)


def test_fuzz_manifests_and_entries(tmp_path, seeds):
    rng = np.random.default_rng(1)
    _write(tmp_path / "ds", seeds)
    manifest = tmp_path / "ds" / "manifest.json"
    valid = manifest.read_bytes()
    for data in _bad_files(rng, valid, b"{"):
        manifest.write_bytes(data)
        _only_dataset_errors(Dataset, tmp_path / "ds")
        _only_dataset_errors(lambda p: _writer(p), tmp_path / "ds")     # the writer reads it too
    for value in ([], "x", {"format": "dhagrasp-warp-dataset", "version": 1, "objects": {}},
                  {"format": "dhagrasp-warp-dataset", "version": 1, "objects": [1]},
                  {"format": "dhagrasp-warp-dataset", "version": 1, "objects": [{"mesh": "x"}]},
                  {"format": "dhagrasp-warp-dataset", "version": 1, "objects": [{"code": "a", "mesh": 3}]},
                  {"format": "other", "version": 1}, {"format": "dhagrasp-warp-dataset", "version": 9}):
        manifest.write_text(json.dumps(value))
        with pytest.raises(DatasetError, match="manifest.json"):
            read_manifest(tmp_path / "ds")
    manifest.write_bytes(valid)
    entry = tmp_path / "ds" / "grasps" / f"{CODE}.json"
    for data in _bad_files(rng, entry.read_bytes(), b"{"):
        entry.write_bytes(data)
        _only_dataset_errors(lambda p: _writer(p.parent.parent).entry(CODE), entry)
    (tmp_path / "ds" / "grasps" / f"{CODE}.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(DatasetError, match=f"{CODE}.npz"):
        Dataset(tmp_path / "ds").grasps(CODE)


def test_fuzz_anchor_npy_files(tmp_path, seeds):
    rng = np.random.default_rng(2)
    _, pose, scale = seeds
    right, left = ShadowHand("right", dtype=torch.float64), ShadowHand("left", dtype=torch.float64)
    write_dexgraspnet(tmp_path / "valid.npy", right, pose, scale)
    valid = (tmp_path / "valid.npy").read_bytes()
    path = tmp_path / "a.npy"
    readers = (lambda p: read_npy_list(p, True), lambda p: read_dexgraspnet(p, right, True),
               lambda p: read_bimangrasp(p, right, left, True))
    for data in _bad_files(rng, valid, b"\x93NUMPY"):
        path.write_bytes(data)
        for read in readers:
            _only_dataset_errors(read, path)
    qpos = read_npy_list(tmp_path / "valid.npy", True)[0]["qpos"]
    nan_q = {**qpos, next(iter(qpos)): float("nan")}
    for entries in ([1, 2], [{"scale": 1.0}], [{"scale": "big", "qpos": qpos}], [{"scale": -1.0, "qpos": qpos}],
                    [{"scale": 1.0, "qpos": {"nope": 1.0}}], [{"scale": 1.0, "qpos": nan_q}],
                    [{"scale": 1.0, "qpos": {k: "x" for k in qpos}}], [{"scale": 1.0, "qpos_right": qpos}]):
        write_npy_list(path, entries)
        for read in readers[1:]:
            with pytest.raises(DatasetError, match="a.npy"):
                read(path)
    path.write_bytes(pickle.dumps([{"scale": 1.0}]))          # a bare pickle is not a .npy
    with pytest.raises(DatasetError, match="not a .npy"):
        read_npy_list(path, True)
    with pytest.raises(DatasetError, match="missing"):
        read_npy_list(tmp_path / "none.npy", True)


def test_prediction_import_and_generate_clis_apply_the_output_rule(tmp_path, seeds, capsys):
    from dhagrasp_warp.dataset import main as dataset_main
    from dhagrasp_warp.dir2grasp.__main__ import main as dir2grasp_main
    from dhagrasp_warp.generate import main as generate_main
    from dhagrasp_warp.text2dir.__main__ import main as text2dir_main

    _write(tmp_path / "ds", seeds)
    before = _snapshot(tmp_path / "ds")
    missing = str(tmp_path / "no-checkpoint")                # the rule is applied before any checkpoint is read
    assert text2dir_main(["predict", str(tmp_path / "ds"), "--out", str(tmp_path / "ds"), "--checkpoint", missing]) == 2
    assert "is the input" in capsys.readouterr().err
    assert dir2grasp_main(["predict", str(tmp_path / "ds"), "--out", str(tmp_path / "ds" / "x"),
                           "--dir2grasp", missing]) == 2
    assert "lies inside the input" in capsys.readouterr().err
    assert generate_main(["--object", CODE, "--text", "both hands on the bottle body", "--out", str(tmp_path / "ds"),
                          "--text2dir", missing, "--dir2grasp", missing]) == 2
    assert "holds another dataset" in capsys.readouterr().err
    hand = ShadowHand("right", dtype=torch.float64)
    (tmp_path / "npy").mkdir()
    write_dexgraspnet(tmp_path / "npy" / f"{CODE}.npy", hand, seeds[1], seeds[2])
    write_object(seeds[0], tmp_path / "meshes" / f"{CODE}.obj")
    assert dataset_main(["import", str(tmp_path / "npy"), "--meshes", str(tmp_path / "ds" / "objects"),
                         "--format", "dexgraspnet", "--out", str(tmp_path / "ds"), "--trust-pickle"]) == 2
    assert "holds the input" in capsys.readouterr().err
    assert dataset_main(["import", str(tmp_path / "npy"), "--meshes", str(tmp_path / "meshes"),
                         "--format", "dexgraspnet", "--out", str(tmp_path / "ds"), "--trust-pickle"]) == 2
    assert "holds another dataset" in capsys.readouterr().err
    assert dataset_main(["export", str(tmp_path / "ds"), "--format", "dexgraspnet", "--out", str(tmp_path / "npy")]) == 2
    assert "--force" in capsys.readouterr().err
    assert _snapshot(tmp_path / "ds") == before


# --------------------------------------------------------------------------- merge

def test_merge_keeps_every_file_and_refuses_what_cannot_merge(tmp_path, seeds, capsys):
    from dhagrasp_warp.dataset import main

    obj, pose, scale = seeds
    for name, code, k in (("a", CODE, 4), ("b", "demo-hammer-000", 2)):
        w = _writer(tmp_path / name, {"lr": float(k)})
        w.write(code, obj if code == CODE else demo_object(code), {"right_pose": pose[:k], "scale": scale[:k]},
                {"code": code, "mesh": f"objects/{code}.obj", "kept": k})
        w.finish(totals={"kept": k, "note": "x"}, skipped=[{"code": f"skip-{name}"}])
    assert main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "m"), "--quiet"]) == 0
    m = Dataset(tmp_path / "m")
    assert m.codes == [CODE, "demo-hammer-000"] and m.manifest["kind"] == "single-hand"
    assert m.manifest["totals"] == {"kept": 6, "objects": 2}
    assert m.manifest["skipped"] == [{"code": "skip-a"}, {"code": "skip-b"}]
    assert [d["config"] for d in m.manifest["config"]] == [{"lr": 4.0}, {"lr": 2.0}]
    for name, code in (("a", CODE), ("b", "demo-hammer-000")):   # every object's files byte for byte
        for rel in (f"grasps/{code}.npz", f"grasps/{code}.json", f"objects/{code}.obj", f"objects/{code}.parts.json"):
            assert (tmp_path / "m" / rel).read_bytes() == (tmp_path / name / rel).read_bytes(), rel
    # resume: a merge killed after its first object redoes only the rest, to the same files
    before = _snapshot(tmp_path / "m")
    (tmp_path / "m" / "grasps" / "demo-hammer-000.json").unlink()
    assert main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "m"), "--quiet"]) == 0
    assert _snapshot(tmp_path / "m") == before
    capsys.readouterr()
    # refused, one line each, exit code 2: one input, an object twice, another kind, over its own input, other
    # inputs, an output that is a file
    (tmp_path / "file").write_text("")
    DatasetWriter(tmp_path / "c", "dual-hand", "test", config={}).finish(objects=[])
    cases = [(["merge", str(tmp_path / "a"), "--out", str(tmp_path / "x")], "at least two"),
             (["merge", str(tmp_path / "a"), str(tmp_path / "a"), "--out", str(tmp_path / "x")], "also in"),
             (["merge", str(tmp_path / "a"), str(tmp_path / "c"), "--out", str(tmp_path / "x")], "one kind"),
             (["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "a")], "is the input"),
             (["merge", str(tmp_path / "b"), str(tmp_path / "a"), "--out", str(tmp_path / "m")], "other settings"),
             (["merge", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "file")], "is a file")]
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err
    assert _snapshot(tmp_path / "m") == before

"""SymOpt as a stream over many objects: the mesh-set distance against float64 references and finite
differences, per-row Adam against torch's, and the stream's results bit for bit against the per-object path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from test_kernels import TOL, box_union, points_near, random_ellipsoid, reference_sdf

from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.energies import MeshSDF, MeshSDFSet
from dhagrasp_warp.seed import load_demo_seeds
from dhagrasp_warp.symopt import SymOptConfig, symopt_object
from dhagrasp_warp.symopt.__main__ import main as symopt_main
from dhagrasp_warp.symopt.adam import RowAdam
from dhagrasp_warp.symopt.stream import symopt_objects

CFG = SymOptConfig(hand_points=128, n_object_points=300, max_steps=20, batch_size=8, max_sources=4,
                   full_check=False, squeeze_depth=0.0, contact_rule=False,
                   balance_friction=0.0)  # the rule and the balance: the full-check case below
CODES = ("demo-bottle-000", "demo-flashlight-000", "demo-hammer-000")


@pytest.fixture(scope="module")
def two_meshes():
    rng = np.random.default_rng(30)
    meshes = [random_ellipsoid(rng), box_union(rng)]
    return rng, meshes, [MeshSDF(v, f) for v, f in meshes]


def test_mesh_set_matches_reference_and_each_mesh_bit_for_bit(two_meshes):
    rng, meshes, sdfs = two_meshes
    both = MeshSDFSet(sdfs)
    index = torch.tensor([1, 0, 0, 1, 1])
    p = torch.stack([torch.tensor(points_near(rng, *meshes[k], 40)) for k in index.tolist()])   # (5, 40, 3)
    d, u = both(p, index), both.unsigned(p, index)
    assert d.shape == (5, 40) and d.dtype == torch.float64
    for b, k in enumerate(index.tolist()):
        ref = torch.tensor(reference_sdf(p[b].numpy(), *meshes[k])[0])
        torch.testing.assert_close(d[b], ref, atol=TOL, rtol=0)
        assert torch.equal(d[b], sdfs[k](p[b])) and torch.equal(u[b], sdfs[k].unsigned(p[b]))
    c, n = both.closest(p, index)
    rows = both.bound(index)
    assert torch.equal(rows(p), d) and torch.equal(rows.unsigned(p), u) and torch.equal(rows[1:3](p[1:3]), d[1:3])
    for b, k in enumerate(index.tolist()):
        ck, nk = sdfs[k].closest(p[b])
        assert torch.equal(c[b], ck) and torch.equal(n[b], nk) and torch.equal(rows.closest(p)[0][b], ck)
        # the closest point is where the distance says, on the surface (an independent distance)
        torch.testing.assert_close((p[b] - c[b]).norm(dim=-1), u[b], atol=1e-5, rtol=0)
    q = p[:, :6].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda x: both(x, index), (q,), eps=1e-5, atol=5e-3, rtol=1e-2)
    with pytest.raises(ValueError, match=r"object_index: values must lie in \[0, 2\)"):
        both(p, torch.tensor([0, 1, 2, 0, 0]))
    with pytest.raises(ValueError, match="object_index: expected shape"):
        both(p, torch.tensor([0, 1]))


def test_row_adam_equals_torch_adam_with_rows_that_start_late():
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(6, 62, generator=g)
    grads = [torch.randn(6, 62, generator=g) * 10.0 ** torch.randint(-6, 2, (6, 62), generator=g) for _ in range(40)]
    start = [0, 0, 3, 7, 7, 20]                       # the step at which each row enters the stream
    adam = RowAdam(1e-3, 40, "cpu")
    x, m, v = x0.clone(), torch.zeros_like(x0), torch.zeros_like(x0)
    count = torch.zeros(6, dtype=torch.int64)
    for t in range(40):
        rows = torch.tensor([b for b in range(6) if t >= start[b]])
        xs, ms, vs, cs = x[rows], m[rows], v[rows], count[rows] + 1
        adam.step(xs, torch.stack([grads[t - start[b]][b] for b in rows.tolist()]), ms, vs, cs)
        x[rows], m[rows], v[rows], count[rows] = xs, ms, vs, cs
    for b in range(6):                                # each row alone under torch.optim.Adam
        y = x0[b:b + 1].clone().requires_grad_()
        opt = torch.optim.Adam([y], lr=1e-3)
        for t in range(40 - start[b]):
            y.grad = grads[t][b:b + 1].clone()
            opt.step()
        assert torch.equal(y.detach()[0], x[b])


def _inputs(codes):
    seeds = load_demo_seeds()
    return [(demo_object(c), seeds[c]["right_pose"], seeds[c]["scale"]) for c in codes]


def _counts(counts: dict) -> dict:
    """Counts without the step times (which differ run to run)."""
    return {k: v for k, v in counts.items() if k != "stage_seconds"}


def _assert_same(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k


@pytest.fixture(scope="module")
def hands():
    from dhagrasp_warp.dual_hands import DualHands

    return DualHands.build(CFG.hand_points, "cpu", CFG.seed)


def test_e_pho_dis_equals_object_depth_and_e_dis_bit_for_bit(hands, one_thread):
    """SymOpt's E_pho depths and E_dis with each fingertip point queried once (terms.e_pho_dis) give the values and
    the gradients of object_depth and e_dis apart, to the bit: a MeshSDFSet with rows of two objects, one MeshSDF, and
    one without the box tests; on demo seeds, some fingertip points inside the object, some within the cap outside."""
    from dhagrasp_warp.hand import mirror_pose
    from dhagrasp_warp.terms import e_dis, e_pho_dis, object_depth

    inputs = _inputs(CODES[:2])
    g = torch.Generator().manual_seed(3)
    rp = torch.cat([torch.as_tensor(p[:6], dtype=torch.float32) for _, p, _ in inputs])
    rp[:, :3] += 4e-3 * torch.randn(len(rp), 3, generator=g)          # some fingertips in, some out
    lp = mirror_pose(rp, torch.tensor([1.0, 0.0, 0.0]))
    scale = torch.cat([torch.as_tensor(sc[:6], dtype=torch.float32) for _, _, sc in inputs])
    obj = torch.repeat_interleave(torch.arange(2), 6)
    cap, tips = 5e-3, hands.right.fingertip_index
    sdfs = [MeshSDF(o.vertices, o.faces, check_finite=False) for o, _, _ in inputs]
    plain = MeshSDF(inputs[0][0].vertices, inputs[0][0].faces, check_finite=False, cull=False)
    for sdf, rows, index in ((MeshSDFSet(sdfs, check_finite=False), slice(None), obj), (sdfs[0], slice(0, 6), None),
                             (plain, slice(0, 6), None)):
        got = []
        for fused in (True, False):
            pr = hands.right.surface_points(rp[rows]).detach().requires_grad_()
            pl = hands.left.surface_points(lp[rows]).detach().requires_grad_()
            if fused:
                depth, dis = e_pho_dis(hands, sdf, pr, pl, scale[rows], cap, index)
            else:
                depth = object_depth(sdf, torch.cat((pr, pl), 1), scale[rows], index)
                dis = e_dis(hands, sdf, pr, pl, scale[rows], cap, index)
            (depth.sum(-1) * 100.0 + 7.0 * dis).sum().backward()
            got.append((depth, dis, pr.grad, pl.grad))
        for a, b in zip(*got):
            assert torch.equal(a, b)
        d_tips = got[0][0][:, tips]
        assert (d_tips > 0).any() and (got[0][1] > 0).any()


def test_stream_equals_per_object_path_bit_for_bit(hands, one_thread):
    inputs = _inputs(CODES[:2])
    ticks = []
    streamed = symopt_objects(inputs, hands, CFG, tick=ticks.append)
    for (obj, pose, scale), (arrays, counts, plane, seconds, _) in zip(inputs, streamed):
        ref, ref_counts, ref_plane = symopt_object(obj, pose, scale, hands, CFG)
        _assert_same(ref, arrays)
        assert _counts(counts) == _counts(ref_counts) and plane.to_json() == ref_plane.to_json() and seconds > 0
        assert set(counts["stage_seconds"]) == set(ref_counts["stage_seconds"]) >= {"prepare", "score", "optimise"}
        assert 0 < counts["kept"] < counts["proposals"]
    assert sum(ticks) == sum(c["proposals"] - c["discarded"] for _, c, _, _, _ in streamed)


def test_stream_with_full_check_and_squeeze_equals_per_object_path(hands, one_thread):
    cfg = replace(CFG, full_check=True, squeeze_depth=1e-3, full_spacing=2e-3, full_face_spacing=4e-3,
                  refine_points=(1024,), contact_rule=True, balance_friction=0.5)
    inputs = _inputs(CODES)
    refined = 0
    for (obj, pose, scale), (arrays, counts, _, _, _) in zip(inputs, symopt_objects(inputs, hands, cfg)):
        ref, ref_counts, _ = symopt_object(obj, pose, scale, hands, cfg)
        _assert_same(ref, arrays)
        assert _counts(counts) == _counts(ref_counts) and "failed_contact" in counts and "right_squeeze" in arrays
        refined += counts.get("failed_full_first", 0) > 0 and "failed_full_after_1024" in counts
        # the dense checks and the refinement rounds timed apart, the latter only for objects with pairs refined
        assert set(counts["stage_seconds"]) == set(ref_counts["stage_seconds"])
        assert ("refinement" in counts["stage_seconds"]) == (counts.get("failed_full_first", 0) > 0)
    assert refined >= 2   # the refinement rounds of several objects ran as one stream (refine_stream)


def test_cli_stream_objects_gives_the_same_dataset_and_resumes(tmp_path, one_thread):
    args = ["--objects", *CODES, "--max-sources", "4", "--hand-points", "128", "--object-points", "300",
            "--max-steps", "20", "--batch-size", "8", "--no-full-check", "--squeeze-depth", "0", "--no-progress",
            "--save-trajectories", "3", "--trajectory-every", "3"]
    one, three = tmp_path / "one", tmp_path / "three"
    assert symopt_main([*args, "--out", str(one)]) == 0
    assert symopt_main([*args, "--out", str(three), "--stream-objects", "3", "--sync-every", "4",
                        "--hand-grid", "3"]) == 0   # the hand links' grid step changes no value either
    assert sorted(p.name for p in (one / "trajectories").iterdir()) == \
        sorted(p.name for p in (three / "trajectories").iterdir()) != []
    for code in CODES:
        assert (one / "grasps" / f"{code}.npz").read_bytes() == (three / "grasps" / f"{code}.npz").read_bytes()
        if (one / "trajectories" / f"{code}.npz").is_file():
            a, b = (np.load(d / "trajectories" / f"{code}.npz") for d in (one, three))
            assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)
    done = three / "grasps" / f"{CODES[1]}.json"
    kept = (three / "grasps" / f"{CODES[0]}.json").stat().st_mtime_ns
    done.unlink()                                     # a run killed before this object's entry was written
    assert symopt_main([*args, "--out", str(three), "--stream-objects", "3"]) == 0
    assert done.is_file() and (three / "grasps" / f"{CODES[0]}.json").stat().st_mtime_ns == kept
    assert (one / "grasps" / f"{CODES[1]}.npz").read_bytes() == (three / "grasps" / f"{CODES[1]}.npz").read_bytes()


def test_stream_skips_bad_objects_of_a_group_and_writes_the_rest(tmp_path, one_thread):
    from dhagrasp_warp.store.errors import DatasetError
    from dhagrasp_warp.symopt import demo_sources, run_symopt

    def broken():
        raise DatasetError("object broken (here): no grasps")

    good = demo_sources([CODES[0]])[0]
    sources = [replace(good, code="broken", load=broken), good]
    cfg = replace(CFG, max_sources=2)
    with pytest.raises(DatasetError, match="broken"):
        run_symopt(sources, tmp_path / "strict", cfg, progress=False, stream_objects=2)
    report = run_symopt(sources, tmp_path / "out", cfg, progress=False, stream_objects=2, skip_bad=True)
    assert [s["code"] for s in report.skipped] == ["broken"] and [o["code"] for o in report.objects] == [CODES[0]]
    assert (tmp_path / "out" / "grasps" / f"{CODES[0]}.json").is_file()


def test_stream_with_hold_contact_equals_per_object_path(hands, one_thread):
    cfg = replace(CFG, hold_contact=True, contact_rule=True, balance_friction=0.5)
    inputs = _inputs(CODES[:2])
    for (obj, pose, scale), (arrays, counts, _, _, _) in zip(inputs, symopt_objects(inputs, hands, cfg)):
        ref, ref_counts, _ = symopt_object(obj, pose, scale, hands, cfg)
        _assert_same(ref, arrays)
        assert _counts(counts) == _counts(ref_counts)


def test_stream_syncing_every_few_steps_gives_the_same_pairs(hands, one_thread):
    """Stopped rows stay masked between host syncs: the same arrays as a sync every step."""
    from dhagrasp_warp.symopt.stream import optimise_works
    from dhagrasp_warp.symopt.core import prepare_object, score_works

    def run(k):
        works = [prepare_object(o, p, s, hands, CFG, "cpu", score=False) for o, p, s in _inputs(CODES[:2])]
        score_works(works, CFG)
        return optimise_works(works, CFG, sync_every=k)

    every, third = run(1), run(3)
    for (a, _), (b, _) in zip(every, third):
        _assert_same(a, b)
    assert sum(len(a["steps"]) for a, _ in every) > 0
    with pytest.raises(ValueError, match="sync_every must be at least 1"):
        run(0)


def test_stall_stop_counts_updates_since_the_lowest_depth():
    from dhagrasp_warp.symopt.core import stall_stop

    best, best_at = torch.full((2,), float("inf")), torch.zeros(2, dtype=torch.int64)
    seen = []
    for c, d in enumerate([[5.0, 5.0], [4.0, 5.0], [4.0, 6.0], [4.5, 5.0], [3.0, 5.0]]):
        seen.append(stall_stop(torch.tensor(d), torch.full((2,), c), best, best_at, 3).tolist())
    # row 0 reaches new lows at 0, 1 and 4; row 1 only at 0 (equal is no new low): stalled from 3 updates on
    assert seen == [[False, False], [False, False], [False, False], [False, True], [False, True]]
    assert best.tolist() == [3.0, 5.0] and best_at.tolist() == [4, 0]
    with pytest.raises(ValueError, match="stall_steps must be 0"):
        SymOptConfig(stall_steps=-1)


def test_stall_stop_ends_pairs_early_and_keeps_the_others_as_they_were(hands, one_thread):
    """A stalled pair stops, not kept; every other pair runs as without the test, so the pairs kept with it are
    pairs kept without it, bit for bit; the stream (syncing every few steps) gives the per-object path's pairs."""
    from dhagrasp_warp.symopt.core import optimise_pairs, prepare_object, score_works

    cfg = replace(CFG, stall_steps=3)
    stalled, counted = 0, []
    for obj, pose, scale in _inputs(CODES[:2]):
        w = prepare_object(obj, pose, scale, hands, cfg, "cpu", score=False)
        score_works([w], cfg)
        args = (w.rp[w.pairs[0]], w.lp[w.pairs[1]], torch.as_tensor(w.scale[w.pairs[0]], dtype=torch.float32))
        base, stall = optimise_pairs(w.energy, *args, CFG), optimise_pairs(w.energy, *args, cfg)
        assert (stall["steps"] <= base["steps"]).all() and not (stall["kept"] & ~base["kept"]).any()
        early = stall["steps"] < base["steps"]
        assert not stall["kept"][early].any()
        same = ~early
        for k in ("right_pose", "left_pose", "kept", "depth_hh", "depth_ho"):
            assert np.array_equal(stall[k][same], base[k][same]), k
        stalled += int(early.sum())
        counted.append(int((~stall["kept"] & (stall["steps"] < cfg.max_steps)).sum()))   # the manifest's "stalled"
    assert stalled > 0
    inputs = _inputs(CODES[:2])
    streamed = symopt_objects(inputs, hands, cfg, sync_every=3)
    for (obj, pose, scale), (arrays, counts, _, _, _), n in zip(inputs, streamed, counted):
        ref, ref_counts, _ = symopt_object(obj, pose, scale, hands, cfg)
        _assert_same(ref, arrays)
        assert _counts(counts) == _counts(ref_counts) and counts["stalled"] == n
    assert "stalled" not in symopt_object(*inputs[0], hands, CFG)[1]   # off: no count

"""Many objects in one Newton model: per-world meshes, mass and inertia; packed validation equals the
per-object path (Newton on the CPU runs mujoco_warp) and resumes after a kill -9 (slow: ~1 min on
the 2-core CPU; the default run checks the packed scene against one model per object)."""

import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from dhagrasp_warp.sim.scene import (
    BatchedScene, SimSettings, TrialBatch, filler_hull, object_geometry, padded_hulls, world_com,
)
from dhagrasp_warp.sim.pack import plan_batches
from dhagrasp_warp.sim.validate import (
    PartStore, outcomes, read_dataset, run_key, validate_dataset, validate_sets,
)

from test_validate import pinch_poses, write_dataset

QUICK = SimSettings(duration=0.1)  # 96 steps: a free fall of 4.9 cm, a held box moves micrometres


def cross():
    """A 3 cm cube with a 1 x 1 x 5 cm bar through it along z: two overlapping convex pieces (two hulls)."""
    cube = trimesh.creation.box(extents=[0.03] * 3)
    bar = trimesh.creation.box(extents=[0.01, 0.01, 0.05])
    return trimesh.util.concatenate([cube, bar])


@pytest.fixture(scope="module")
def two_objects(tmp_path_factory):
    """box: the 4 cm pinch (held) and far hands (falls); cross at scale 1 (3 cm: the palms miss it,
    it falls) and 4/3 (4 cm: held)."""
    near, far = pinch_poses(0.0), pinch_poses(0.10)
    box = trimesh.creation.box(extents=[0.04] * 3)
    objects = {
        "box": (box, np.stack([near[0], far[0]]), np.stack([near[1], far[1]]), np.array([1.0, 1.0])),
        "cross": (cross(), np.stack([near[0], near[0]]), np.stack([near[1], near[1]]), np.array([1.0, 4.0 / 3.0])),
    }
    return write_dataset(tmp_path_factory.mktemp("two-objects"), objects)


def test_filler_lies_deep_inside_and_pads_every_object_to_one_hull_count():
    g = object_geometry(cross().vertices, cross().faces, 1000.0)
    assert len(g.hulls) == 2
    v, f = filler_hull(g)
    cube = max((trimesh.Trimesh(*h) for h in g.hulls), key=lambda h: h.volume)
    # every filler vertex is at least 4/5 of the deepest hull's inradius (the cube's 1.5 cm) inside it
    depth = trimesh.proximity.signed_distance(cube, v)
    assert depth.min() > 0.8 * 0.015 - 1e-9
    assert trimesh.Trimesh(v, f).volume > 0  # outward faces: a valid convex piece
    box = object_geometry(*(lambda m: (m.vertices, m.faces))(trimesh.creation.box(extents=[0.04] * 3)), 1000.0)
    padded = padded_hulls(box, 3)
    assert len(padded) == 3 and padded[0] is box.hulls[0] and padded[1] is padded[2]
    with pytest.raises(ValueError, match="cannot pad"):
        padded_hulls(g, 1)


def test_each_world_gets_its_own_mesh_mass_and_inertia():
    """Two worlds, two objects of different size, hull count and mass: MuJoCo-Warp's per-world mesh
    ids, masses and principal inertias are each world's own, and each world moves as the object's
    own one-world model does (the 4 cm box stays in the pinch, the 3 cm cross falls out of it)."""
    box = trimesh.creation.box(extents=[0.04] * 3)
    a = object_geometry(box.vertices, box.faces, 1000.0)
    b = object_geometry(cross().vertices, cross().faces, 500.0)
    r, l = pinch_poses(0.0)
    trials = TrialBatch(np.stack([r, r]), np.stack([l, l]), np.array([[0, 0, -1.0]] * 2), np.ones(2),
                        object_index=np.array([0, 1]))
    short = SimSettings(duration=0.05)  # 48 steps: a free fall of 1.2 cm
    scene = BatchedScene([a, b], trials, short, "cpu")
    m = scene.solver.mjw_model
    obj = scene.object_body_local + 1  # MuJoCo body 0 is the world
    np.testing.assert_allclose(m.body_mass.numpy()[:, obj], [a.mass, b.mass], rtol=1e-6)
    for w, g in enumerate((a, b)):
        np.testing.assert_allclose(np.sort(m.body_inertia.numpy()[w, obj]), np.linalg.eigvalsh(g.inertia), rtol=1e-5)
        np.testing.assert_allclose(m.body_ipos.numpy()[w, obj], g.com, atol=1e-7)
    dataid = m.geom_dataid.numpy()
    object_geoms = np.flatnonzero(m.geom_bodyid.numpy() == obj)
    assert len(object_geoms) == 2 and dataid.shape[0] == 2
    assert set(dataid[0, object_geoms]).isdisjoint(dataid[1, object_geoms])  # world 1 has its own meshes
    poses, touching = scene.run()
    moved, _ = outcomes(poses, world_com([a, b], trials))
    assert moved[0] < 1e-3 < 1e-2 < moved[1] and touching.tolist() == [True, False]
    for w, g in enumerate((a, b)):
        alone, touch = BatchedScene(g, trials.slice(w, w + 1), short, "cpu").run()
        np.testing.assert_allclose(outcomes(alone, g.com)[0], moved[w], atol=1e-4)
        assert touch[0] == touching[w]


@pytest.fixture(scope="module")
def packed_after_kill(two_objects, tmp_path_factory):
    """The packed run of ``two_objects`` (batches of 3 grasps, so the first spans both objects):
    a process validating it is killed with SIGKILL right after its first batch was written, and
    the same run again resumes from that batch."""
    out = tmp_path_factory.mktemp("packed")
    key = run_key([1.0], QUICK, "newton", 18, None, "dataset", "objects")
    script = textwrap.dedent(f"""
        import os, signal
        from dhagrasp_warp.sim.scene import SimSettings
        from dhagrasp_warp.sim.validate import PartStore, run_key, validate_dataset
        key = run_key([1.0], SimSettings(duration=0.1), "newton", 18, None, "dataset", "objects")
        validate_dataset({str(two_objects)!r}, [1.0], SimSettings(duration=0.1), "cpu", max_worlds=18,
                         parts=PartStore({str(out / 'parts')!r}, key),
                         progress=lambda n: os.kill(os.getpid(), signal.SIGKILL))
    """)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    first = sorted((out / "parts").glob("*.npz"))
    stamps = {p.name: p.stat().st_mtime_ns for p in first}
    done = []
    result = validate_dataset(two_objects, [1.0], QUICK, "cpu", max_worlds=18, progress=done.append,
                              parts=PartStore(out / "parts", key))
    return result, stamps, done, out


def test_batches_span_objects_in_dataset_order(two_objects):
    sets = read_dataset(two_objects)
    packed = plan_batches(sets, 6, 18, "objects")
    # objects of different hull counts (1 and 2) and scales share a model
    assert [[(s.set_index, s.scale, list(s.positions), s.first_world) for s in b] for b in packed] == [
        [(0, 1.0, [0, 1], 0), (1, 1.0, [0], 12)], [(1, 4.0 / 3.0, [1], 0)]]
    same = plan_batches([sets[1], sets[1]], 6, 18, "objects")   # equal hull counts: one model spans both
    assert [[(s.set_index, list(s.positions), s.first_world) for s in b] for b in same] == [
        [(0, [0], 0), (0, [1], 6), (1, [0], 12)], [(1, [1], 0)]]
    per_object = plan_batches(sets, 6, 18, "object")
    assert [[(s.set_index, list(s.positions)) for s in b] for b in per_object] == [
        [(0, [0, 1])], [(1, [0])], [(1, [1])]]
    # "groups": the box's 12 trials fill half of 18 worlds: a model of its own; the cross's two scales packed
    groups = plan_batches(sets, 6, 18, "groups")
    assert [[(s.set_index, s.scale, list(s.positions), s.first_world) for s in b] for b in groups] == [
        [(0, 1.0, [0, 1], 0)], [(1, 1.0, [0], 0), (1, 4.0 / 3.0, [1], 6)]]
    # a large group ends the packed batch before it: the batches stay in dataset order
    between = plan_batches([sets[1], sets[0], sets[1]], 6, 18, "groups")
    assert [[(s.set_index, list(s.positions)) for s in b] for b in between] == [
        [(0, [0]), (0, [1])], [(1, [0, 1])], [(2, [0]), (2, [1])]]


@pytest.mark.slow
def test_packed_validation_equals_the_per_object_path_and_resumes_after_kill_9(two_objects, packed_after_kill):
    packed, stamps, done, out = packed_after_kill
    assert list(stamps) == ["batch-00000000-3.npz"]  # the killed process finished the first batch only
    assert {p.name: p.stat().st_mtime_ns for p in (out / "parts").glob("batch-00000000-*.npz")} == stamps
    assert done == [3, 1] and sorted(p.name for p in (out / "parts").glob("*.npz")) == [
        "batch-00000000-3.npz", "batch-00000003-1.npz"]
    single = validate_dataset(two_objects, [1.0], QUICK, "cpu", max_worlds=18, pack="object")
    assert packed.codes == single.codes == ["box", "box", "cross", "cross"]
    np.testing.assert_array_equal(packed.grasp_index, single.grasp_index)
    np.testing.assert_array_equal(packed.ours, single.ours)
    np.testing.assert_array_equal(packed.anchors, single.anchors)
    np.testing.assert_allclose(packed.displacement, single.displacement, atol=1e-4)
    np.testing.assert_allclose(packed.rotation_deg, single.rotation_deg, atol=1e-2)
    # "groups": the box's grasps in a model of their own, as on the per-object path, bit for bit
    groups = validate_dataset(two_objects, [1.0], QUICK, "cpu", max_worlds=18, pack="groups")
    np.testing.assert_array_equal(groups.displacement[:2], single.displacement[:2])
    np.testing.assert_allclose(groups.displacement, single.displacement, atol=1e-4)
    np.testing.assert_array_equal(groups.ours, single.ours)
    # the objects really differ inside one model: the 3 cm cross falls beside the held 4 cm box
    assert packed.success()[:, 0].tolist() == [True, False, False, True]


def test_pack_is_part_of_the_resume_key(tmp_path):
    PartStore(tmp_path / "parts", run_key([1.0], QUICK, "newton", 18, None, "dataset", "objects"))
    with pytest.raises(ValueError, match="pack"):
        PartStore(tmp_path / "parts", run_key([1.0], QUICK, "newton", 18, None, "dataset", "object"))
    # MuJoCo C simulates one object at a time: its runs are per object whatever is asked
    assert run_key([1.0], QUICK, "mujoco-c", 18, None, "dataset", "objects")["pack"] == "object"


def test_one_and_two_hand_sets_never_share_a_batch(two_objects):
    box, cross_set = read_dataset(two_objects)
    single = replace(cross_set, left_pose=None)
    batches = plan_batches([box, single], 6, 60, "objects")
    assert [[(s.set_index, len(s.positions)) for s in b] for b in batches] == [[(0, 2)], [(1, 1), (1, 1)]]


def test_short_batches_fill_up_to_a_power_of_two_grasps():
    from dhagrasp_warp.sim.validate import filled_worlds

    assert [filled_worlds(6 * g, 6, 6 * 113) for g in (1, 2, 3, 5, 64, 65, 113)] == \
        [6, 12, 24, 48, 384, 678, 678]
    assert filled_worlds(30, 6, 0) == 30 and filled_worlds(36, 36, 36) == 36
    from dhagrasp_warp.sim.pack import BatchSegment
    from dhagrasp_warp.sim.validate import batch_worlds

    plan = [[BatchSegment(0, 1.0, np.arange(4))], [BatchSegment(1, 1.0, np.arange(3))]]   # 4 grasps, then 3
    assert batch_worlds(plan, 6, 24, "objects", True) == [24, 24]
    assert batch_worlds(plan, 6, 24, "objects", False) == batch_worlds(plan, 6, 24, "object", True) == [24, 18]
    assert batch_worlds(plan[:1], 6, 24, "objects", True) == [24]
    # "groups": a large group's chunks (a group of half a model or more) are filled to its largest chunk (one
    # layout), the packed batches of the small groups as with "objects"
    plan = [[BatchSegment(0, 1.0, np.arange(n))] for n in (5, 4)] + [[BatchSegment(1, 1.0, np.arange(3))]] + [
        [BatchSegment(2, 1.0, np.arange(2)), BatchSegment(3, 1.0, np.arange(2))], [BatchSegment(3, 1.0, np.arange(1))]]
    assert batch_worlds(plan, 6, 48, "groups", True) == [30, 30, 24, 24, 6]
    assert batch_worlds(plan, 6, 48, "groups", False) == [30, 24, 18, 24, 6]
    assert batch_worlds(plan, 6, 48, "objects", True) == [48, 24, 24, 24, 6]


@pytest.mark.slow
def test_filling_a_short_batch_with_copies_changes_no_result(two_objects):
    box, cross_set = read_dataset(two_objects)
    sets = [box.rows(np.array([0, 1, 0])), cross_set.rows(slice(0, 1))]  # batches: the box's three, the cross's one
    short = SimSettings(duration=0.05)
    plain = validate_sets(sets, [1.0], short, "cpu", max_worlds=24, fill=False)
    filled = validate_sets(sets, [1.0], short, "cpu", max_worlds=24, fill=True)  # the box's 18 worlds + 6 copies
    np.testing.assert_array_equal(filled.displacement, plain.displacement)
    np.testing.assert_array_equal(filled.contact, plain.contact)


def test_the_next_batch_is_built_while_the_last_one_simulates(two_objects, monkeypatch):
    """validate_sets prepares batch k+1 before it reads batch k's result (on CUDA the build overlaps the
    simulation), and each interleaved batch gives exactly what simulating it alone gives."""
    from dhagrasp_warp.sim import backends

    real, log, short = backends.get_backend("newton"), [], SimSettings(duration=0.05)

    class Watched:   # the real Newton backend, its calls logged and each result checked against a lone run
        name, packs_objects = "newton", True

        def prepare(self, geometry, trials, settings, device=None):
            log.append("prepare")
            batch = real.prepare(geometry, trials, settings, device)

            class Batch:
                def launch(self):
                    log.append("launch")
                    batch.launch()

                def result(self):
                    log.append("result")
                    out = batch.result()
                    alone = real.simulate(geometry, trials, settings, device)
                    assert np.array_equal(out.poses, alone.poses) and np.array_equal(out.contact, alone.contact)
                    return out

            return Batch()

        def device_name(self, device):
            return real.device_name(device)

        def clear(self):
            real.clear()

    monkeypatch.setitem(backends.BACKENDS, "newton", Watched())
    result = validate_sets(read_dataset(two_objects), [1.0], short, "cpu", max_worlds=18)
    assert log == ["prepare", "launch", "prepare", "result", "launch", "result"]
    assert result.codes == ["box", "box", "cross", "cross"] and result.wall_time > 0


def test_the_command_takes_pack():
    from dhagrasp_warp.validate import build_parser

    assert build_parser().parse_args(["DATA"]).pack == "groups"
    assert build_parser().parse_args(["DATA", "--pack", "object"]).pack == "object"
    assert build_parser().parse_args(["DATA", "--pack", "objects"]).pack == "objects"
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["DATA", "--pack", "worlds"])
    assert e.value.code == 2


def test_worlds_of_many_different_hulls_compile_with_the_mjcf_contact_pairs():
    """Worlds holding different meshes in 14 hull slots (an object of 14 boxes at two scales) beside a
    3-box object padded to 14 compile in SolverMuJoCo (with one collision group for every shape,
    Newton 1.8's mask compiler gave up past 12 such slots), and its masks collide exactly the pairs
    the hands' MJCF gives MuJoCo C: every hand geom with every hull, no hand with itself or the other
    hand, no two hulls."""
    def boxes(k, scale=1.0):
        m = trimesh.util.concatenate([trimesh.creation.box([0.02, 0.02, 0.02]).apply_translation([0.03 * i, 0, 0])
                                      for i in range(k)])
        return object_geometry(m.vertices * scale, m.faces, 1000.0)

    many, small, few = boxes(14), boxes(14, 0.8), boxes(3)
    r, l = pinch_poses(0.10)
    trials = TrialBatch(np.stack([r] * 3), np.stack([l] * 3), np.array([[0, 0, -1.0]] * 3), np.ones(3),
                        object_index=np.array([0, 1, 2]))
    scene = BatchedScene([many, small, few], trials, SimSettings(duration=0.01), "cpu")
    m = scene.solver.mjw_model
    body = m.geom_bodyid.numpy()
    contype, conaffinity = m.geom_contype.numpy(), m.geom_conaffinity.numpy()
    obj = scene.object_body_local + 1   # MuJoCo body 0 is the world
    hulls = np.flatnonzero(body == obj)
    hands = np.flatnonzero((body != obj) & (body > 0))
    assert len(hulls) == 14 and len(hands) > 0
    collide = ((contype[:, None] & conaffinity[None, :]) | (contype[None, :] & conaffinity[:, None])) != 0
    assert not collide[np.ix_(hulls, hulls)].any()
    assert collide[np.ix_(hands, hulls)].all()
    assert not collide[np.ix_(hands, hands)].any()   # the hands touch neither themselves nor each other


@pytest.mark.filterwarnings("ignore:Value for njmax is changed")
def test_a_world_out_of_constraint_room_is_flagged(two_objects):
    """mujoco_warp drops constraint rows past njmax without a word: every step's overflow bits are kept per
    world, and the run's result (and trials.npz) says which trials ran out. Asked for 8 rows a world,
    MjWarp gives this model its minimum (116), and the 4 cm box held between two palms needs more; the far
    hands' box touches nothing and needs none."""
    sets = read_dataset(two_objects)[:1]
    short = SimSettings(duration=0.02)
    roomy = validate_sets(sets, [1.0], short, "cpu")
    tight = validate_sets(sets, [1.0], replace(short, njmax=8), "cpu")
    assert roomy.overflow_count == 0 and roomy.overflow.shape == (2, 1, 6)
    assert tight.overflow[0].all() and not tight.overflow[1].any() and tight.overflow_count == 6


def test_a_scene_rewritten_for_another_batch_of_its_layout_gives_a_new_scenes_results():
    """BatchedScene.rewrite: a scene that ran one batch, given another of the same layout (other grasps,
    frictions and gravity, the same objects per world), gives bit for bit what a scene built for it gives
    (CPU); a batch of another layout is refused."""
    box = trimesh.creation.box(extents=[0.04] * 3)
    a = object_geometry(box.vertices, box.faces, 1000.0)
    b = object_geometry(cross().vertices, cross().faces, 500.0)
    near, far = pinch_poses(0.0), pinch_poses(0.10)
    down, side = np.array([[0, 0, -1.0]] * 2), np.array([[1.0, 0, 0]] * 2)
    first = TrialBatch(np.stack([near[0], far[0]]), np.stack([near[1], far[1]]), down, np.array([1.0, 0.5]),
                       object_index=np.array([0, 1]))
    second = TrialBatch(np.stack([far[0], near[0]]), np.stack([far[1], near[1]]), side, np.array([0.2, 2.0]),
                        object_index=np.array([0, 1]))
    short = SimSettings(duration=0.05)
    scene = BatchedScene([a, b], first, short, "cpu")
    ran_first = scene.run()
    scene.rewrite([a, b], second)
    again = scene.run()
    fresh = BatchedScene([a, b], second, short, "cpu").run()
    for got, want in zip(again, fresh):
        np.testing.assert_array_equal(got, want)
    assert not np.array_equal(ran_first[0], again[0])   # another batch: other results
    with pytest.raises(ValueError, match="layout"):
        scene.rewrite([b, a], second)   # the objects swapped between the worlds


def test_a_rewritten_scene_of_one_object_takes_the_new_palms_and_constants():
    """One object (Newton converts one world and replicates it): the palms are MuJoCo mocap bodies, and the
    constants MuJoCo computes at the first world's palm (body_invweight0, ...) follow a rewrite, so the rewritten
    scene's model and results are a new scene's, bit for bit (CPU); before, it kept its first batch's constants."""
    box = object_geometry(*(lambda m: (m.vertices, m.faces))(trimesh.creation.box(extents=[0.04] * 3)), 1000.0)
    near, far = pinch_poses(0.0), pinch_poses(0.004)
    down = np.array([[0, 0, -1.0]] * 2)
    first = TrialBatch(np.stack([near[0], far[0]]), np.stack([near[1], far[1]]), down, np.ones(2))
    second = TrialBatch(np.stack([far[0], near[0]]), np.stack([far[1], near[1]]), down[:, [2, 1, 0]], np.ones(2))
    short = SimSettings(duration=0.05)
    scene = BatchedScene(box, first, short, "cpu")
    scene.run()
    scene.rewrite(box, second)
    fresh = BatchedScene(box, second, short, "cpu")
    for name in ("body_pos", "body_quat", "body_invweight0", "dof_invweight0", "actuator_acc0"):
        np.testing.assert_array_equal(getattr(scene.solver.mjw_model, name).numpy(),
                                      getattr(fresh.solver.mjw_model, name).numpy(), err_msg=name)
    for got, want in zip(scene.run(), fresh.run()):
        np.testing.assert_array_equal(got, want)


def test_batches_of_one_layout_reuse_a_scene_with_the_same_results(two_objects):
    """validate_sets: three batches of two of the box's grasps have one layout; the second, prepared while the
    first is in flight, waits on the CPU for the first one's scene (rewritten at its launch, not built), and so
    does the third; the results equal those of a run that builds every batch (CPU, bit for bit)."""
    from dhagrasp_warp.sim.backends import NewtonBackend

    box, _ = read_dataset(two_objects)
    sets = [box.rows(np.array([0, 1, 1, 0, 0, 1]))]
    short = SimSettings(duration=0.05)
    reused, fresh = NewtonBackend(), NewtonBackend(reuse=False)
    a = validate_sets(sets, [1.0], short, "cpu", max_worlds=12, backend=reused)
    b = validate_sets(sets, [1.0], short, "cpu", max_worlds=12, backend=fresh)
    assert (reused.builds, reused.rewrites) == (1, 2) and (fresh.builds, fresh.rewrites) == (3, 0)
    np.testing.assert_array_equal(a.displacement, b.displacement)
    np.testing.assert_array_equal(a.rotation_deg, b.rotation_deg)
    np.testing.assert_array_equal(a.contact, b.contact)
    validate_sets(sets, [1.0], short, "cpu", max_worlds=12, backend=reused)
    assert reused.builds == 2   # nothing kept from the last run: its scenes went with it


@pytest.mark.skipif(not __import__("warp").is_cuda_available(), reason="needs CUDA")
def test_on_cuda_a_batch_of_the_layout_in_flight_builds_a_second_scene(two_objects):
    """On CUDA the batch prepared while the first of its layout simulates builds a scene of its own (on the side
    stream, overlapped) rather than waiting; the third rewrites the first scene, the fourth the second; verdicts
    as a run that builds every batch (GPU rounding aside: displacements within 1e-5 m)."""
    from dhagrasp_warp.sim.backends import NewtonBackend

    box, _ = read_dataset(two_objects)
    sets = [box.rows(np.array([0, 1, 1, 0, 0, 1, 1, 0]))]
    short = SimSettings(duration=0.05)
    reused, fresh = NewtonBackend(), NewtonBackend(reuse=False)
    a = validate_sets(sets, [1.0], short, "cuda:0", max_worlds=12, backend=reused)
    b = validate_sets(sets, [1.0], short, "cuda:0", max_worlds=12, backend=fresh)
    assert (reused.builds, reused.rewrites) == (2, 2) and (fresh.builds, fresh.rewrites) == (4, 0)
    np.testing.assert_allclose(a.displacement, b.displacement, atol=1e-5)
    np.testing.assert_array_equal(a.contact, b.contact)

"""Dir2Grasp: a tiny model overfits a few grasps; losses against independent references; TTA lowers E_T
on every grasp, re-measured with trimesh in float64; checkpoints and bad inputs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from dhagrasp_warp.dataset import atomic_save_npz, write_manifest
from dhagrasp_warp.demo import SYMMETRY_AXIS, demo_object
from dhagrasp_warp.dir2grasp import (Dir2Grasp, Dir2GraspConfig, Dir2GraspOutput, DualHands, LossConfig, TTAConfig,
                                     TTAEnergy, TrainConfig, adapt, build_training_set, object_diameter, train)
from dhagrasp_warp.dir2grasp.losses import geodesic, l_hand, l_pen
from dhagrasp_warp.energies import MeshSDF, e_phh, e_pho
from dhagrasp_warp.hand import mirror_pose
from dhagrasp_warp.mirror import surface_centroid
from dhagrasp_warp.objects import write_object
from dhagrasp_warp.seed import load_demo_seeds

CODE = "demo-bottle-000"
TINY = Dir2GraspConfig(n_points=256, width=32, centres=(64, 16), neighbours=16)


pytestmark = pytest.mark.usefixtures("one_thread")


def make_dataset(folder: Path, codes=(CODE,), k: int = 3) -> Path:
    """A small dual-hand dataset: shipped right-hand seeds and their mirror images as left hands."""
    seeds = load_demo_seeds()
    entries = []
    for code in codes:
        obj = demo_object(code)
        right = torch.as_tensor(seeds[code]["right_pose"][:k], dtype=torch.float32)
        scale = seeds[code]["scale"][:k].astype(np.float32)
        centre = torch.as_tensor(surface_centroid(obj.vertices, obj.faces) * scale[0], dtype=torch.float32)
        left = mirror_pose(right, torch.eye(3)[SYMMETRY_AXIS[obj.category]], centre)
        write_object(obj, folder / "objects" / f"{code}.obj")
        atomic_save_npz(folder / "grasps" / f"{code}.npz", right_pose=right.numpy(), left_pose=left.numpy(),
                        scale=scale)
        entries.append({"code": code, "mesh": f"objects/{code}.obj", "category": obj.category})
    write_manifest(folder, {"kind": "dual-hand", "objects": entries})
    return folder


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("d2g"))


@pytest.fixture(scope="module")
def tset(dataset):
    return build_training_set(dataset, n_points=TINY.n_points)


@pytest.fixture(scope="module")
def hands():
    return DualHands.build(256)


def test_training_set_labels(tset, dataset):
    assert len(tset) == 3 and tset.pose.shape == (3, 2, 31)
    assert tset.meta["dataset"] == dataset.name, "the folder's name, not the training machine's path"
    assert tset.contact.shape == (3, 256, 2) and tset.part.shape == (3, 256, 2)
    assert bool(tset.mask.any(-1).all()), "every seed hand touches the object"
    norms = tset.directions.norm(dim=-1)
    assert torch.allclose(norms[tset.mask], torch.ones(()), atol=1e-5) and bool((norms[~tset.mask] == 0).all())
    v = tset.meshes[0][0]
    brute = np.sqrt(((v[:, None] - v[None]) ** 2).sum(-1)).max()
    assert tset.diameter[0].item() == pytest.approx(brute, rel=1e-6)
    assert object_diameter(v) == pytest.approx(brute, rel=1e-12)


def test_tiny_model_overfits_a_few_grasps(tset, hands):
    torch.manual_seed(1)
    init = Dir2Grasp(TINY)
    c = tset.cloud
    with torch.no_grad():
        before = init(tset.points[c], tset.normals[c], tset.directions, tset.mask, tset.diameter[c])
    model, history = train(tset, TINY, LossConfig(), TrainConfig(epochs=250, batch_size=4, lr=2e-3, hand_points=256))
    first, last = history[0], history[-1]
    assert all(type(v) is float for k, v in last.items() if k != "epoch")
    assert last["total"] < 0.2 * first["total"]
    with torch.no_grad():
        out = model(tset.points[c], tset.normals[c], tset.directions, tset.mask, tset.diameter[c])
    for o, bound in ((before, None), (out, 0.01)):
        pred, true = hands.points(o.poses()), hands.points(tset.pose)
        err = max(float((p - t).norm(dim=-1).mean()) for p, t in zip(pred, true))
        if bound is None:
            assert err > 0.05  # untrained hands are centimetres off ...
        else:
            assert err < bound  # ... trained ones within 1 cm on average, both hands
    acc = (out.part_logits.argmax(-1) == tset.part).float().mean()
    assert acc > 0.9
    assert float((out.contact - tset.contact).abs().mean()) < 0.5 * float((before.contact - tset.contact).abs().mean())


def test_translation_scaling_and_outputs(tset):
    torch.manual_seed(0)
    c = tset.cloud
    args = (tset.points[c], tset.normals[c], tset.directions, tset.mask, tset.diameter[c])
    for scaled in (True, False):
        model = Dir2Grasp(Dir2GraspConfig(**{**TINY.to_json(), "scale_translation": scaled}))
        with torch.no_grad():
            out = model(*args)
        want = out.translation * tset.diameter[c][:, None, None] if scaled else out.translation
        assert torch.allclose(out.poses()[..., :3], want)
        R = out.rotation
        assert torch.allclose(R.transpose(-1, -2) @ R, torch.eye(3).expand_as(R), atol=1e-5)
        assert torch.allclose(torch.linalg.det(R), torch.ones(()), atol=1e-5)
        assert out.part_logits.shape == (3, 256, 2, 7) and bool(((out.contact > 0) & (out.contact < 1)).all())


def test_a_stopped_run_resumes_to_the_uninterrupted_result(tset, tmp_path):
    cfg = TrainConfig(epochs=3, batch_size=2, lr=2e-3, hand_points=128)
    whole, h_whole = train(tset, TINY, LossConfig(), cfg, state=tmp_path / "whole.pt")
    cut = TrainConfig(epochs=3, batch_size=2, lr=2e-3, hand_points=128, max_minutes=1e-9)
    _, h_first = train(tset, TINY, LossConfig(), cut, state=tmp_path / "cut.pt")
    assert len(h_first) == 1
    resumed, h_resumed = train(tset, TINY, LossConfig(), cfg, state=tmp_path / "cut.pt", resume=True)
    assert h_resumed == h_whole and resumed.meta["epochs_run"] == 3
    for a, b in zip(whole.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="other settings.*model differ"):
        train(tset, replace(TINY, width=16), LossConfig(), cfg, state=tmp_path / "cut.pt", resume=True)


def test_held_out_objects_select_the_best_epoch_and_resume_with_it(tmp_path):
    """With a held-out set of other objects each epoch records its L2 there, the model returned has the weights of
    the epoch where it was lowest (re-measured here), patience stops the run, and a resumed run keeps its best."""
    from dhagrasp_warp.dataset import DatasetError
    from dhagrasp_warp.dir2grasp.train import LossBatches, given_held_out, held_out_loss, held_out_split

    data = make_dataset(tmp_path / "data", codes=(CODE, "demo-bottle-001", "demo-hammer-000", "demo-hammer-001"))
    fit, held = held_out_split(data, fraction=0.5, seed=0)
    assert len(held) == 2 and not set(fit) & set(held) and {c.split("-")[1] for c in held} == {"bottle", "hammer"}
    ts, val = (build_training_set(data, n_points=TINY.n_points, codes=c) for c in (fit, held))
    cfg = TrainConfig(epochs=8, batch_size=2, lr=2e-2, hand_points=128)   # a high step: held-out L2 goes up and down
    model, history = train(ts, TINY, LossConfig(), cfg, val=val)
    losses = [h["val_total"] for h in history]
    best = int(np.argmin(losses))
    assert model.meta["best_epoch"] == best and model.meta["best_val_total"] == losses[best]
    again = held_out_loss(model, LossBatches(val, model, "cpu"), DualHands.build(128, seed=0), LossConfig(), 2)
    assert again["total"] == pytest.approx(losses[best], rel=1e-6)
    plain, h_plain = train(ts, TINY, LossConfig(), cfg)   # no held-out set: the same training steps
    assert [h["total"] for h in h_plain] == [h["total"] for h in history]
    if best < len(history) - 1:   # the last epoch's weights are not the ones returned
        assert not all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(), model.state_dict().values()))
    stopped, h_stop = train(ts, TINY, LossConfig(), replace(cfg, patience=1), val=val)
    first_worse = next(k for k in range(1, len(losses)) if losses[k] >= min(losses[:k]))
    assert len(h_stop) == first_worse + 1
    cut = replace(cfg, max_minutes=1e-9)
    train(ts, TINY, LossConfig(), cut, state=tmp_path / "cut.pt", val=val)
    resumed, h_resumed = train(ts, TINY, LossConfig(), cfg, state=tmp_path / "cut.pt", resume=True, val=val)
    assert h_resumed == history and resumed.meta["best_epoch"] == best
    for a, b in zip(model.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="held_out differ"):
        train(ts, TINY, LossConfig(), cfg, state=tmp_path / "cut.pt", resume=True)
    # held-out objects given by name (--val-objects): the same split, whatever else the folder holds
    assert given_held_out(data, None, list(reversed(held))) == (fit, sorted(held))
    assert given_held_out(data, fit[:1] + held, held) == (fit[:1], sorted(held))
    with pytest.raises(DatasetError, match="every training object"):
        given_held_out(data, held, held)


def test_precomputed_centres_give_the_same_output(tset):
    torch.manual_seed(0)
    model = Dir2Grasp(TINY)
    c = tset.cloud
    args = (tset.points[c], tset.normals[c], tset.directions, tset.mask, tset.diameter[c])
    centres = model.centres(tset.points)  # once per cloud, as train() does
    assert centres[0].shape == (1, 64) and centres[1].shape == (1, 16)
    with torch.no_grad():
        assert torch.equal(model(*args).poses(), model(*args, tuple(x[c] for x in centres)).poses())


def test_l_pen_takes_each_sample_on_its_own_object(tset, hands):
    v, f = tset.meshes[0]
    sdfs = [MeshSDF(v, f), MeshSDF(1.5 * v, f)]  # the larger copy swallows more of the hands
    poses = tset.pose.repeat(2, 1, 1).requires_grad_()
    cloud = torch.tensor([1, 0, 1, 0, 1, 0])  # pose b on both objects: rows b and b + 3
    pr, pl = hands.points(poses)
    got = l_pen(hands, sdfs, cloud, poses, (pr, pl))
    T = hands.right.link_transforms(poses[:, 0])
    want = torch.cat([e_pho(sdfs[c], torch.cat((pr[b:b + 1], pl[b:b + 1]), 1))
                      + e_phh(hands.right_sdf, pl[b:b + 1], T[b:b + 1]) for b, c in enumerate(cloud.tolist())])
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)
    assert bool((got[:3] != got[3:]).all()) and bool(got.max() > 0)
    grad, = torch.autograd.grad(got.sum(), poses, retain_graph=True)  # the points are shared
    grad_want, = torch.autograd.grad(want.sum(), poses)
    torch.testing.assert_close(grad, grad_want, rtol=1e-4, atol=1e-6)


def test_geodesic_and_l_hand_against_references(tset, hands):
    rng = np.random.default_rng(3)
    Ra, Rb = Rotation.random(16, random_state=rng), Rotation.random(16, random_state=rng)
    ref = (Ra.inv() * Rb).magnitude()
    got = geodesic(torch.as_tensor(Ra.as_matrix()), torch.as_tensor(Rb.as_matrix())).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-5)
    # a prediction equal to the target has zero L_hand; moving one palm by delta shows up as |delta| / d
    pose = tset.pose
    d = tset.diameter[tset.cloud]

    def output(p):
        return Dir2GraspOutput(part_logits=None, contact=None, translation=p[..., :3] / d[:, None, None],
                               rot6d=p[..., 3:9], joints=p[..., 9:], diameter=d, scale_translation=True)

    terms = l_hand(output(pose), pose, hands, LossConfig())
    assert all(float(terms[k]) < 1e-5 for k in ("trans", "joints", "verts")) and float(terms["geo"]) < 2e-3
    moved = pose.clone()
    moved[:, 0, 0] += 0.01
    terms = l_hand(output(moved), pose, hands, LossConfig())
    np.testing.assert_allclose(float(terms["trans"]), float((0.5 * 0.01 / d).mean()), rtol=1e-4)
    np.testing.assert_allclose(float(terms["verts"]), 0.5 * 0.01, rtol=1e-4)


def _reference_e_t(obj_v, obj_f, poses, hit_dirs, valid, centre, hands):
    """E_con and E_D re-measured in float64: trimesh closest points and trimesh ray casts."""
    mesh = trimesh.Trimesh(obj_v, obj_f, process=False)
    pr, pl = (p.double().numpy() for p in hands.points(poses))
    tips = hands.right.fingertip_mask.numpy()
    part = hands.right.point_part.numpy()
    e_con, e_d = [], []
    for b in range(len(pr)):
        con, dd = 0.0, 0.0
        for h, pts in enumerate((pr[b], pl[b])):
            con += trimesh.proximity.closest_point(mesh, pts[tips])[1].mean()
            ks = [k for k in range(6) if valid[b, h, k]]
            dists = []
            for k in ks:
                loc, _, _ = mesh.ray.intersects_location([centre], [hit_dirs[b, h, k]])
                first = loc[np.argmin(np.linalg.norm(loc - centre, axis=1))]
                dists.append(np.linalg.norm(pts[part == k] - first, axis=1).min())
            dd += np.mean(dists) if dists else 0.0
        e_con.append(con)
        e_d.append(dd)
    return np.array(e_con), np.array(e_d)


def test_tta_lowers_e_t_on_every_grasp(tset, hands):
    rng = np.random.default_rng(5)
    obj_v, obj_f = tset.meshes[0]
    sdf = MeshSDF(obj_v, obj_f)
    centre = tset.points[0].mean(0)
    poses = tset.pose.repeat(2, 1, 1).clone()
    poses[..., :3] += torch.as_tensor(rng.normal(0, 0.01, (6, 2, 3)), dtype=torch.float32)
    poses[..., 9:] += torch.as_tensor(rng.normal(0, 0.1, (6, 2, 22)), dtype=torch.float32)
    D, M = tset.directions.repeat(2, 1, 1, 1), tset.mask.repeat(2, 1, 1)
    energy = TTAEnergy(hands, sdf, centre, TTAConfig(steps=15, lr=1e-3))
    res = adapt(energy, poses, D, M)
    assert bool((res.e_t < res.e_t_init).all()), (res.e_t, res.e_t_init)
    lo, hi = hands.right.joint_lower, hands.right.joint_upper
    assert bool(((res.poses[..., 9:] >= lo - 1e-6) & (res.poses[..., 9:] <= hi + 1e-6)).all())
    _, valid = energy.targets(D, M)
    e_con, e_d = _reference_e_t(obj_v, obj_f, res.poses, D.double().numpy(), valid.numpy(),
                                centre.double().numpy(), hands)
    np.testing.assert_allclose(res.terms["E_con"].numpy(), e_con, rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(res.terms["E_D"].numpy(), e_d, rtol=1e-3, atol=1e-6)
    again = adapt(energy, poses, D, M)
    assert torch.equal(again.poses, res.poses)  # same inputs, same result on CPU


def _concatenated_forward(model: Dir2Grasp, points, normals, directions, mask, diameter, centres):
    """The network as the paper's PointNet++ + heads read, every layer on its concatenated input (the
    grouped [rel, feature] of each set abstraction, [h, g, ...] of each head with g copied to every point):
    the independent reference of the model's factored first layers."""
    from dhagrasp_warp.dir2grasp.model import N_CLASSES, gather

    def sa(layer, xyz, feat, idx):
        cxyz = gather(xyz, idx)
        nn_idx = torch.cdist(cxyz, xyz).topk(min(model.cfg.neighbours, xyz.shape[1]), dim=-1, largest=False).indices
        rel = (gather(xyz, nn_idx) - cxyz[:, :, None]) / diameter[:, None, None, None]
        return cxyz, layer.mlp(torch.cat((rel, gather(feat, nn_idx)), -1)).amax(dim=2)

    B, N, _ = points.shape
    f0 = model.point_features(points, normals, directions, mask, diameter)
    x1, f1 = sa(model.sa1, points, f0, centres[0])
    x2, f2 = sa(model.sa2, x1, f1, centres[1])
    g = model.glob(torch.cat(((x2 - points.mean(1, keepdim=True)) / diameter[:, None, None], f2), -1)).amax(1)
    h = torch.cat((model.fp1(points, f0, x1, model.fp2(x1, f1, x2, f2)), g[:, None].expand(-1, N, -1)), -1)
    part = model.part_head(h)
    part_p = part.reshape(B, N, 2, N_CLASSES).softmax(-1).reshape(B, N, -1)
    contact = torch.sigmoid(model.contact_head(torch.cat((h, part_p), -1)))
    pooled = model.hand_points(torch.cat((h, part_p, contact), -1)).amax(1)
    return part, contact, model.hand_head(torch.cat((pooled, g), -1))


def test_factored_layers_equal_the_concatenated_network(tset):
    """The set abstractions apply their first layer's feature columns once per point and the heads their
    global-feature columns once per sample; values and gradients equal the concatenated layers in float64."""
    torch.manual_seed(3)
    model = Dir2Grasp(TINY).double()
    c = tset.cloud
    args = (tset.points[c].double(), tset.normals[c].double(), tset.directions.double(), tset.mask,
            tset.diameter[c].double())
    centres = model.centres(args[0])
    out = model(*args, centres)
    part, contact, hand = _concatenated_forward(model, *args, centres)
    assert torch.allclose(out.part_logits.reshape(part.shape), part, rtol=0, atol=1e-12)
    assert torch.allclose(out.contact, contact, rtol=0, atol=1e-12)
    mine = torch.cat((out.translation, out.rot6d, out.joints), -1).reshape(hand.shape)
    assert torch.allclose(mine, hand, rtol=0, atol=1e-12)
    weights = torch.randn_like(hand)
    grads = [torch.autograd.grad((y * weights).sum() + z.sum(), list(model.parameters()))
             for y, z in ((mine, out.contact), (hand, contact))]
    for a, b in zip(*grads):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)


def test_checkpoint_round_trip_and_bad_files(tset, tmp_path):
    torch.manual_seed(0)
    model = Dir2Grasp(TINY).eval()
    path = tmp_path / "d2g.pt"
    model.save(path, {"note": "tiny"})
    loaded = Dir2Grasp.load(path)
    c = tset.cloud
    args = (tset.points[c], tset.normals[c], tset.directions, tset.mask, tset.diameter[c])
    with torch.no_grad():
        assert torch.equal(model(*args).poses(), loaded(*args).poses())
    assert loaded.cfg == TINY and loaded.meta == {"note": "tiny"}
    with pytest.raises(ValueError, match="not found"):
        Dir2Grasp.load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt"):
        Dir2Grasp.load(tmp_path / "junk.pt")


def test_bad_inputs_name_the_problem(tset, tmp_path):
    model = Dir2Grasp(TINY)
    c = tset.cloud
    good = dict(points=tset.points[c], normals=tset.normals[c], directions=tset.directions, mask=tset.mask,
                diameter=tset.diameter[c])
    for name, bad, msg in (("directions", tset.directions[:, :1], "directions: expected shape"),
                           ("diameter", -tset.diameter[c], "diameter: must be > 0"),
                           ("points", tset.points[c] * float("nan"), "points: contains NaN")):
        with pytest.raises(ValueError, match=msg):
            model(**{**good, name: bad})
    with pytest.raises(ValueError, match="n_points >= centres"):
        Dir2GraspConfig(n_points=32, centres=(64, 16))
    with pytest.raises(ValueError, match="max_minutes must be > 0"):
        TrainConfig(max_minutes=-1.0)
    for bad in (dict(epochs=0), dict(batch_size=0), dict(lr=0.0)):  # else an empty run, a traceback later
        with pytest.raises(ValueError, match="epochs, batch_size, hand_points must be >= 1"):
            TrainConfig(**bad)
    single = tmp_path / "single"
    write_manifest(single, {"objects": [{"code": CODE}]})
    write_object(demo_object(CODE), single / "objects" / f"{CODE}.obj")
    atomic_save_npz(single / "grasps" / f"{CODE}.npz", right_pose=tset.pose[:, 0].numpy(),
                    scale=np.ones(3, np.float32))
    with pytest.raises(ValueError, match="no left_pose"):
        build_training_set(single, n_points=64)

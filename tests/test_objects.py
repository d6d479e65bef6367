"""Object loading, checks and normalisation against float64 numpy references."""

import os
import warnings

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from dhagrasp_warp.objects import (
    NORMALISED_RADIUS,
    MeshError,
    ObjectMesh,
    load_object,
    normalize_mesh,
    normalized,
    write_object,
)


def _random_closed_mesh(seed: int):
    """A random convex polytope (scipy hull of random points) with shuffled vertex order."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(40, 3)) * rng.uniform(0.5, 2.0, size=3) + rng.normal(size=3)
    hull = ConvexHull(points)
    used = np.unique(hull.simplices)
    order = rng.permutation(used)
    remap = np.empty(len(points), np.int64)
    remap[order] = np.arange(len(order))
    faces = remap[hull.simplices]
    vertices = points[order]
    # orient every face outwards (scipy's simplices are unoriented)
    centroid = vertices.mean(axis=0)
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", normal, tri[:, 0] - centroid) < 0
    faces[flip] = faces[flip][:, ::-1]
    return vertices, faces


@pytest.mark.parametrize("seed, ext", list(enumerate(["obj", "stl", "ply", "off", "glb"])))
def test_load_formats_keep_geometry_and_order(tmp_path, seed, ext):
    vertices, faces = _random_closed_mesh(seed)
    path = tmp_path / f"thing.{ext}"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a closed mesh must load without warnings
        obj = load_object(path)
    tol = 1e-6  # obj export keeps 8 digits, glb stores float32
    assert obj.code == "thing" and obj.watertight and obj.source == str(path)
    assert obj.vertices.dtype == np.float64 and obj.faces.dtype == np.int64
    # the same triangles in the same order (STL stores three vertices per face: merged here)
    np.testing.assert_allclose(obj.vertices[obj.faces], vertices[faces], atol=tol)
    assert len(obj.vertices) == len(vertices)
    if ext != "stl":
        np.testing.assert_allclose(obj.vertices, vertices, atol=tol)
        np.testing.assert_array_equal(obj.faces, faces)
    assert obj.face_part is None and obj.part_names == () and obj.scale == 1.0


def test_scene_is_concatenated(tmp_path):
    a, fa = _random_closed_mesh(1)
    b, fb = _random_closed_mesh(2)
    scene = trimesh.Scene([trimesh.Trimesh(a, fa, process=False),
                           trimesh.Trimesh(b + 10.0, fb, process=False)])
    scene.export(tmp_path / "two.glb")
    obj = load_object(tmp_path / "two.glb")
    assert len(obj.faces) == len(fa) + len(fb) and obj.watertight
    np.testing.assert_allclose(obj.vertices.max(axis=0), (b + 10.0).max(axis=0), atol=1e-5)


def test_dexgraspnet_meshdata_folder(tmp_path):
    vertices, faces = _random_closed_mesh(3)
    folder = tmp_path / "core-mug-1a2b3c"
    (folder / "coacd").mkdir(parents=True)
    trimesh.Trimesh(vertices, faces, process=False).export(folder / "coacd" / "decomposed.obj")
    obj = load_object(folder, scale=0.08)
    assert obj.code == "core-mug-1a2b3c" and obj.category == "mug" and obj.scale == 0.08
    assert obj.source.endswith(os.path.join("coacd", "decomposed.obj"))
    np.testing.assert_allclose(obj.vertices, vertices, atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_normalize_mesh(seed):
    vertices, faces = _random_closed_mesh(seed)
    vertices = vertices * 7.3 + np.array([3.0, -2.0, 11.0])
    out = normalize_mesh(vertices, faces)
    assert abs(np.linalg.norm(out, axis=1).max() - 1.0 / 1.03) < 1e-12
    np.testing.assert_allclose(0.5 * (out.max(axis=0) + out.min(axis=0)), 0.0, atol=1e-9)
    # a similarity transform: pairwise distance ratios are kept
    i, j = np.arange(len(vertices) - 1), np.arange(1, len(vertices))
    ratio = np.linalg.norm(out[i] - out[j], axis=1) / np.linalg.norm(vertices[i] - vertices[j], axis=1)
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    np.testing.assert_allclose(normalize_mesh(out, faces), out, atol=1e-14)  # idempotent


def test_normalized_keeps_physical_size():
    vertices, faces = _random_closed_mesh(4)
    obj = normalized(ObjectMesh("x", vertices * 0.2, faces, scale=1.0))
    assert abs(np.linalg.norm(obj.vertices, axis=1).max() - NORMALISED_RADIUS) < 1e-12
    centre = 0.5 * (vertices.max(axis=0) + vertices.min(axis=0)) * 0.2
    np.testing.assert_allclose(obj.vertices * obj.scale + centre, vertices * 0.2, atol=1e-12)
    physical = obj.scaled(obj.scale)
    assert physical.scale == 1.0
    np.testing.assert_allclose(physical.vertices, obj.vertices * obj.scale)


def _write_text(path, text):
    path.write_text(text)
    return path


def _bad_cases(tmp):
    tilted = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0], [1, 1, -1]], float)  # plane x+y+z=1
    return {
        "missing": (tmp / "missing.obj", "no such"),
        "unreadable": (_write_text(tmp / "garbage.ply", "ply\nformat binary_little_endian 1.0\n"
                                   "element vertex 99\nend_header\n\x01\x02"), "cannot read"),
        "empty": (_write_text(tmp / "nofaces.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "empty"),
        "nonfinite": (_write_text(tmp / "nan.obj", "v 0 0 0\nv 1 0 0\nv 0 1 nan\nv 0 0 1\n"
                                  "f 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"), "non-finite"),
        "coplanar": (_write_text(tmp / "flat.obj", "".join(f"v {x} {y} {z}\n" for x, y, z in tilted)
                                 + "f 1 2 3\nf 2 4 3\nf 1 3 2\nf 2 3 4\n"), "zero volume"),
        "collinear": (_write_text(tmp / "line.obj", "v 0 0 0\nv 1 1 1\nv 2 2 2\nv 3 3 3\n"
                                  "f 1 2 3\nf 2 3 4\n"), "zero volume"),
    }


@pytest.mark.parametrize("case", ["missing", "unreadable", "empty", "nonfinite", "coplanar",
                                  "collinear"])
def test_bad_meshes_raise_mesh_error_naming_the_file(tmp_path, case):
    path, fault = _bad_cases(tmp_path)[case]
    with pytest.raises(MeshError) as info:
        load_object(path)
    assert path.name in str(info.value) and fault in str(info.value)
    assert isinstance(info.value, ValueError)


def test_not_watertight_warns_and_stays_usable(tmp_path):
    box = trimesh.creation.box()
    path = tmp_path / "open_box.obj"
    trimesh.Trimesh(box.vertices, box.faces[1:], process=False).export(path)
    with pytest.warns(UserWarning, match="open_box.obj.*not watertight"):
        obj = load_object(path)
    assert not obj.watertight and len(obj.faces) == 11


def test_parts_sidecar_round_trip(tmp_path):
    vertices, faces = _random_closed_mesh(5)
    rng = np.random.default_rng(5)
    obj = ObjectMesh("demo-thing-007", vertices, faces, face_part=rng.integers(0, 3, len(faces)),
                     part_names=("a", "b", "c"), category="thing", scale=0.17)
    path = write_object(obj, tmp_path / "demo-thing-007.obj")
    back = load_object(path)
    np.testing.assert_array_equal(back.vertices, obj.vertices)  # full precision, order kept
    np.testing.assert_array_equal(back.faces, obj.faces)
    np.testing.assert_array_equal(back.face_part, obj.face_part)
    assert (back.part_names, back.category, back.scale, back.code) == \
        (("a", "b", "c"), "thing", 0.17, "demo-thing-007")
    assert load_object(path, scale=0.5).scale == 0.5


def test_bad_sidecar_names_it(tmp_path):
    vertices, faces = _random_closed_mesh(6)
    obj = ObjectMesh("t", vertices, faces, face_part=np.zeros(len(faces), np.int64),
                     part_names=("only",))
    path = write_object(obj, tmp_path / "t.obj")
    sidecar = tmp_path / "t.parts.json"
    sidecar.write_text(sidecar.read_text().replace('"face_part": [0, ', '"face_part": ['))
    with pytest.raises(MeshError, match="t.parts.json.*one label per face"):
        load_object(path)


def test_object_mesh_checks_labels():
    vertices, faces = _random_closed_mesh(7)
    with pytest.raises(MeshError, match="labels must lie in"):
        ObjectMesh("bad", vertices, faces, face_part=np.full(len(faces), 2), part_names=("a", "b"))
    with pytest.raises(MeshError, match="vertices must be"):
        ObjectMesh("bad", vertices[:, :2], faces)


def test_sample_surface_points_lie_on_their_faces():
    vertices, faces = _random_closed_mesh(8)
    obj = ObjectMesh("s", vertices, faces)
    points, normals, face = obj.sample_surface(500, seed=3)
    again = obj.sample_surface(500, seed=3)
    np.testing.assert_array_equal(points, again[0])
    assert not np.array_equal(points, obj.sample_surface(500, seed=4)[0])
    a, b, c = (vertices[faces[face, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(normals, n, atol=1e-9)  # outward unit face normals
    np.testing.assert_allclose(np.einsum("ij,ij->i", points - a, n), 0.0, atol=1e-12)
    # barycentric coordinates in [0, 1]
    m = np.stack([b - a, c - a], axis=2)
    uv = np.array([np.linalg.lstsq(m[i], (points - a)[i], rcond=None)[0] for i in range(len(m))])
    assert (uv >= -1e-9).all() and (uv.sum(axis=1) <= 1 + 1e-9).all()
    # area-weighted: the largest face gets its share of the samples
    area = 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                         vertices[faces[:, 2]] - vertices[faces[:, 0]]), axis=1)
    big = np.argmax(area)
    expected = 500 * area[big] / area.sum()
    assert abs((face == big).sum() - expected) < 5 * np.sqrt(expected) + 2


def _usd_stage(path, meshes, meters_per_unit=0.01):
    """A USD stage with one Xform per mesh: meshes [(points, counts, indices, translate, scale, rotate_z_deg)]."""
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    for i, (points, counts, indices, translate, scale, angle) in enumerate(meshes):
        xf = UsdGeom.Xform.Define(stage, f"/World/part{i}")
        xf.AddTranslateOp().Set(Gf.Vec3d(*translate))
        xf.AddRotateZOp().Set(float(angle))
        xf.AddScaleOp().Set(Gf.Vec3d(*scale))
        mesh = UsdGeom.Mesh.Define(stage, f"/World/part{i}/mesh")
        mesh.GetPointsAttr().Set([Gf.Vec3f(*map(float, p)) for p in points])
        mesh.GetFaceVertexCountsAttr().Set([int(c) for c in counts])
        mesh.GetFaceVertexIndicesAttr().Set([int(k) for k in indices])
    stage.GetRootLayer().Save()
    return path


CUBE = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
CUBE_QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]  # outward


@pytest.mark.parametrize("ext", ["usda", "usdc"])
def test_usd_stage_meshes_posed_fanned_and_concatenated(tmp_path, ext):
    """Quads and triangles of two posed meshes, read back against the same construction in numpy: each
    polygon (v0, v1, ..., vn) becomes (v0, vk, vk+1) in order, points go through scale, rotation, translation."""
    hull_v, hull_f = _random_closed_mesh(4)
    meshes = [(CUBE, [4] * 6, np.ravel(CUBE_QUADS), (1.0, 2.0, 3.0), (2.0, 3.0, 4.0), 0.0),
              (hull_v, [3] * len(hull_f), hull_f.ravel(), (-5.0, 0.5, 0.0), (1.0, 1.0, 1.0), 30.0)]
    obj = load_object(_usd_stage(tmp_path / f"two.{ext}", meshes))
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    want_v = [CUBE * (2.0, 3.0, 4.0) + (1.0, 2.0, 3.0), hull_v @ rot.T + (-5.0, 0.5, 0.0)]
    want_f = [np.array([[q[0], q[k], q[k + 1]] for q in CUBE_QUADS for k in (1, 2)]), hull_f + len(CUBE)]
    np.testing.assert_allclose(obj.vertices, np.concatenate(want_v), atol=1e-5)   # points are float32 in USD
    np.testing.assert_array_equal(obj.faces, np.concatenate(want_f))
    assert obj.watertight and obj.scale == 0.01 and obj.code == "two"   # scale: the stage's metersPerUnit
    assert load_object(tmp_path / f"two.{ext}", scale=0.5).scale == 0.5


def test_usd_assets_of_warp_load():
    """A real scanned mesh every install has: the Stanford bunny of Warp's example assets."""
    import warp

    bunny = load_object(os.path.join(os.path.dirname(warp.__file__), "examples", "assets", "bunny.usd"), scale=0.1)
    assert bunny.vertices.shape == (6102, 3) and len(bunny.faces) > 12000 and bunny.scale == 0.1
    extent = bunny.vertices.max(0) - bunny.vertices.min(0)
    np.testing.assert_allclose(extent, [1.612916, 1.6189482, 1.2305002], rtol=1e-6)


def test_bad_usd_names_the_file(tmp_path):
    (tmp_path / "junk.usda").write_text("#usda 1.0\n(\n  this is not usd\n")
    with pytest.raises(MeshError, match="junk.usda"):
        load_object(tmp_path / "junk.usda")
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "empty.usda"))
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    with pytest.raises(MeshError, match="empty.usda: no UsdGeom.Mesh"):
        load_object(tmp_path / "empty.usda")
    bad = _usd_stage(tmp_path / "bad.usda", [(CUBE, [4] * 6, np.ravel(CUBE_QUADS)[:-1], (0, 0, 0), (1, 1, 1), 0.0)])
    with pytest.raises(MeshError, match="bad.usda: mesh /World/part0/mesh has inconsistent"):
        load_object(bad)

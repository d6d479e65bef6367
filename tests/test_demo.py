"""The procedural demo set: categories, part labels, closed convex parts, sizes, seeds, symmetry."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, cKDTree

from dhagrasp_warp.demo import (
    CATEGORIES,
    PARTS,
    SYMMETRY_AXIS,
    demo_object,
    demo_objects,
    write_demo_set,
)
from dhagrasp_warp.objects import load_object


@pytest.fixture(scope="module")
def objects():
    return demo_objects(n_variants=3, seed=0)


def test_nine_categories_three_variants(objects):
    assert set(CATEGORIES) == {"bottle", "pistol", "flashlight", "hammer", "headphones",
                               "lightbulb", "lock", "knife", "USBstick"}
    assert [o.category for o in objects] == [c for c in CATEGORIES for _ in range(3)]
    assert [o.code for o in objects] == [f"demo-{c}-{v:03d}" for c in CATEGORIES for v in range(3)]
    for o in objects:
        assert o.part_names == PARTS[o.category] and o.source is None


def test_every_face_has_a_valid_part_and_every_part_has_faces(objects):
    for o in objects:
        assert o.face_part.shape == (len(o.faces),)
        counts = np.bincount(o.face_part, minlength=len(o.part_names))
        assert len(counts) == len(o.part_names) and (counts > 0).all(), o.code


def _components(faces, n_vertices):
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), (n_vertices,) * 2)
    return connected_components(graph, directed=False)[1]


def test_closed_outward_convex_components(objects):
    for o in objects:
        # closed and consistently oriented: every directed edge appears once, its reverse once
        directed = np.concatenate([o.faces[:, [0, 1]], o.faces[:, [1, 2]], o.faces[:, [2, 0]]])
        keys = directed[:, 0] * len(o.vertices) + directed[:, 1]
        reverse = directed[:, 1] * len(o.vertices) + directed[:, 0]
        assert len(np.unique(keys)) == len(keys), o.code
        assert np.isin(reverse, keys).all(), o.code
        assert o.watertight
        # each connected component is a convex solid with outward faces: its signed volume
        # equals the volume of its convex hull
        label = _components(o.faces, len(o.vertices))
        for c in np.unique(label):
            faces = o.faces[label[o.faces[:, 0]] == c]
            tri = o.vertices[faces]
            signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
            hull = ConvexHull(o.vertices[np.unique(faces)]).volume
            assert abs(signed - hull) < 1e-9 + 1e-6 * hull, (o.code, c, signed, hull)
            # a component belongs to one part
            assert len(np.unique(o.face_part[label[o.faces[:, 0]] == c])) == 1, o.code


def test_normalised_with_physical_scale(objects):
    for o in objects:
        assert abs(np.linalg.norm(o.vertices, axis=1).max() - 1 / 1.03) < 1e-12, o.code
        np.testing.assert_allclose(0.5 * (o.vertices.max(0) + o.vertices.min(0)), 0, atol=1e-9)
        size = np.ptp(o.vertices * o.scale, axis=0).max()
        assert 0.10 <= size <= 0.30, (o.code, size)


def test_more_seeds_stay_in_size_range():
    for o in demo_objects(n_variants=4, seed=11):
        size = np.ptp(o.vertices * o.scale, axis=0).max()
        assert 0.10 <= size <= 0.30 and o.watertight, (o.code, size)


def test_same_seed_same_meshes_different_seed_different(objects):
    again = demo_objects(n_variants=3, seed=0)
    other = demo_objects(n_variants=3, seed=1)
    for a, b, c in zip(objects, again, other):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)
        np.testing.assert_array_equal(a.face_part, b.face_part)
        assert a.scale == b.scale
        assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)
    variants = [o.vertices for o in objects[:3]]
    assert not np.allclose(variants[0], variants[1])


def test_demo_object_matches_the_set(objects):
    o = demo_object("demo-lock-002")
    np.testing.assert_array_equal(o.vertices, objects[CATEGORIES.index("lock") * 3 + 2].vertices)
    assert demo_object("knife", variant=1).code == "demo-knife-001"
    with pytest.raises(ValueError, match="teapot"):
        demo_object("teapot")
    with pytest.raises(ValueError, match="demo-<category>-<variant>"):
        demo_object("demo-bottle-x")


def _chamfer(a, b):
    return cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()


def test_symmetry_plane_is_found_by_axis_reflection(objects):
    for o in objects:
        axis = SYMMETRY_AXIS[o.category]
        mirror = np.ones(3)
        mirror[axis] = -1
        # exact by construction: the reflected vertex set is the vertex set
        assert cKDTree(o.vertices).query(o.vertices * mirror)[0].max() < 1e-9, o.code
        # SymOpt's test on a surface sample: the chosen plane has the smallest Chamfer distance
        points, _, _ = o.sample_surface(4000, seed=1)
        chamfer = []
        for k in range(3):
            flip = np.ones(3)
            flip[k] = -1
            chamfer.append(_chamfer(points, points * flip))
        assert chamfer[axis] <= 1.15 * min(chamfer), (o.code, chamfer)
        assert chamfer[axis] < 0.6 * max(chamfer), (o.code, chamfer)


def test_write_demo_set_round_trip(tmp_path, objects):
    paths = write_demo_set(tmp_path, n_variants=1, seed=0)
    assert len(paths) == len(CATEGORIES)
    for path, o in zip(paths, objects[::3]):
        back = load_object(path)
        assert (back.code, back.category, back.part_names, back.scale) == \
            (o.code, o.category, o.part_names, o.scale)
        np.testing.assert_array_equal(back.vertices, o.vertices)
        np.testing.assert_array_equal(back.faces, o.faces)
        np.testing.assert_array_equal(back.face_part, o.face_part)
        assert back.watertight

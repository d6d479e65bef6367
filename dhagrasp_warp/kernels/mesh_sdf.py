"""Warp kernels on triangle meshes: signed and unsigned distance and depth with gradients (on one mesh, or on a
set of meshes with a mesh per batch row, so one launch serves pairs on different objects), closest
points, ray hits and the fused E_pho reduction (DHAGrasp Eq. 2). No torch here.

Signs come from the generalised winding number (``wp.Mesh(..., support_winding_number=True)``),
so meshes with small holes and unions of overlapping closed parts (DexGraspNet's CoACD pieces,
unions of primitives) classify inside points correctly. Distances are to the nearest triangle.
"""

from dataclasses import dataclass

import numpy as np
import warp as wp

from .grids import GRID_TOL, NO_BOUND, grid_nodes, nearest_node, unbound_near_holes

MAX_DIST = 1.0e6  # metres; "unbounded" closest-point search


@dataclass
class TriMesh:
    """A Warp mesh with winding-number support and its axis-aligned bounds (float32, metres)."""

    mesh: wp.Mesh
    lower: wp.vec3
    upper: wp.vec3
    max_dist: float  # just over |upper - lower|: any point in the box is closer than this to the surface
    ids: wp.array = None   # (1,) uint64: this mesh as a one-mesh set (the distance kernels' mesh argument)
    rows: wp.array = None  # (1,) int32 zeros: the row index of the one-mesh set (unused with per_row = 0)
    lowers: wp.array = None  # (1,) vec3: ``lower`` as a one-mesh set's boxes (the depth kernel's)
    uppers: wp.array = None  # (1,) vec3: ``upper``, likewise
    grid: "MeshGrids" = None  # this mesh's signed-distance grid (a one-node grid without bound: none)


@dataclass
class MeshGrids:
    """The signed-distance grids (``grids.py``) of M meshes as device arrays, for the depth and near kernels:
    node values one mesh after another (``values``), and per mesh its first node, node counts and spacing; a
    grid's first node is its mesh's box corner ``lower``. A mesh without a grid has one node of value
    2 * NO_BOUND (no bound)."""

    values: wp.array   # (sum of node counts,) float
    offset: wp.array   # (M,) int32
    dims: wp.array     # (M,) vec3i
    spacing: wp.array  # (M,) float


def check_mesh(vertices, faces, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh on the host; return float32 (V, 3) vertices and int32 (F, 3) faces.

    Raises ValueError naming ``name`` for wrong shapes or dtypes, non-finite vertices, empty meshes,
    out-of-range indices, or a mesh whose triangles are all degenerate.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ValueError(f"{name}: vertices must have shape (V, 3) with V > 0, got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"{name}: faces must have shape (F, 3) with F > 0, got {f.shape}")
    if not np.issubdtype(v.dtype, np.floating):
        raise ValueError(f"{name}: vertices must be floating point, got dtype {v.dtype}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{name}: faces must be integer indices, got dtype {f.dtype}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name}: vertices contain NaN or inf")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"{name}: face indices must lie in [0, {v.shape[0]}), got [{f.min()}, {f.max()}]")
    tri = v[f].astype(np.float64)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not (area2 > 0.0).any():
        raise ValueError(f"{name}: all {f.shape[0]} faces are degenerate (zero area)")
    return v.astype(np.float32), f.astype(np.int32)


def build_mesh(vertices, faces, device, name: str = "mesh", grid_nodes: int = 0) -> TriMesh:
    """Validate and upload a mesh once; the BVH and winding-number data live on ``device``. ``grid_nodes`` > 1:
    also a signed-distance grid over its box, that many nodes along its longest side (the depth and near
    kernels skip the points it proves outside; the same results, fewer mesh queries)."""
    v, f = check_mesh(vertices, faces, name)
    mesh = wp.Mesh(
        points=wp.array(v, dtype=wp.vec3, device=device),
        indices=wp.array(f.reshape(-1), dtype=wp.int32, device=device),
        support_winding_number=True,
    )
    lo, hi = v.min(axis=0), v.max(axis=0)
    tri = TriMesh(mesh, wp.vec3(*lo), wp.vec3(*hi), 1.01 * float(np.linalg.norm(hi - lo)) + 1.0e-6,
                  wp.array(np.array([mesh.id], dtype=np.uint64), dtype=wp.uint64, device=device),
                  wp.zeros(1, dtype=wp.int32, device=device),
                  wp.array(lo[None], dtype=wp.vec3, device=device), wp.array(hi[None], dtype=wp.vec3, device=device))
    if grid_nodes > 1:
        spacing = float((hi - lo).max()) / (grid_nodes - 1)
        dims = (np.floor((hi - lo) / spacing) + 2).astype(np.int32)   # last node at or past upper
        values = distance_grid(tri, v, f, lo, dims, spacing, device)
    else:
        spacing, dims, values = 1.0, np.ones(3, np.int32), np.full(1, 2.0 * NO_BOUND, np.float32)
    tri.grid = _grids([values], [dims], [spacing], device)
    return tri


def _grids(values: list, dims: list, spacing: list, device) -> MeshGrids:
    offset = np.concatenate([[0], np.cumsum([len(g) for g in values])[:-1]]).astype(np.int32)
    return MeshGrids(wp.array(np.concatenate(values).astype(np.float32), dtype=float, device=device),
                     wp.array(offset, dtype=wp.int32, device=device),
                     wp.array(np.array(dims, np.int32).reshape(-1, 3), dtype=wp.vec3i, device=device),
                     wp.array(np.array(spacing, np.float32), dtype=float, device=device))


COARSE_MIN_NODES = 9  # distance_grid: grids with fewer nodes on an axis are computed directly, node by node


def distance_grid(tri: TriMesh, vertices, faces, lower, dims, spacing: float, device,
                  coarse_first: bool = True) -> np.ndarray:
    """Signed distance (negative inside) at the (i, j, k) nodes lower + spacing * (i, j, k), k fastest, of the
    mesh ``tri`` (its ``vertices`` and ``faces``); nodes near a hole carry no bound (``grids.unbound_near_holes``).

    ``coarse_first``: the grid of every other node (step 2 * spacing, itself built so) is computed first; a node
    whose sign that grid's bound proves gets only its closest point, searched within the bound (no winding
    number), the others the full query: the same values, bit for bit, as ``coarse_first=False``'s query of every
    node (``closest_with_sign``), for a fraction of the winding-number queries."""
    nodes = grid_nodes(lower, dims, spacing)
    count = len(nodes)
    dist = wp.empty(count, dtype=float, device=device)
    points = wp.array(nodes, dtype=wp.vec3, device=device)
    dims = np.asarray(dims, np.int32)
    if coarse_first and dims.min() >= COARSE_MIN_NODES:
        coarse_dims = (dims + 1) // 2   # node 2i of this grid is node i of the coarse one
        coarse = distance_grid(tri, vertices, faces, lower, coarse_dims, 2.0 * spacing, device)
        wp.launch(refined_grid_kernel, dim=count, device=device,
                  inputs=[tri.mesh.id, wp.array(coarse, dtype=float, device=device), wp.vec3i(*coarse_dims.tolist()),
                          float(2.0 * spacing), wp.vec3(*np.asarray(lower, np.float32).tolist()), points],
                  outputs=[dist])
    else:
        signed_distance(tri, points, wp.array(np.arange(count, dtype=np.int32), device=device), dist,
                        wp.empty(count, dtype=wp.vec3, device=device))
    return unbound_near_holes(dist.numpy(), lower, dims, spacing, vertices, faces)


@wp.func
def in_box(p: wp.vec3, lower: wp.vec3, upper: wp.vec3):
    return (
        p[0] >= lower[0] and p[1] >= lower[1] and p[2] >= lower[2]
        and p[0] <= upper[0] and p[1] <= upper[1] and p[2] <= upper[2]
    )


@wp.func
def box_distance(p: wp.vec3, lower: wp.vec3, upper: wp.vec3):
    """Distance from p to the box [lower, upper] (0 inside): a lower bound of p's distance to a mesh in it."""
    return wp.length(wp.max(wp.max(lower - p, p - upper), wp.vec3(0.0)))


@wp.func
def distance_and_gradient(mesh: wp.uint64, p: wp.vec3, face: int, u: float, v: float, sign: float):
    """Distance from p to the closest point (face, u, v) and d(sign * distance)/dp.

    The gradient is sign * (p - c) / |p - c|, i.e. the outward direction for a signed field;
    on the surface itself (|p - c| = 0) it falls back to the face normal.
    """
    delta = p - wp.mesh_eval_position(mesh, face, u, v)
    dist = wp.length(delta)
    if dist > 0.0:
        return dist, sign * delta / dist
    return dist, wp.mesh_eval_face_normal(mesh, face)


@wp.func
def mesh_index(rows: wp.array(dtype=wp.int32), per_row: int, i: int):
    """The mesh of flat point i: ``rows[i // per_row]`` (row b's object), or 0 for every point when ``per_row``
    is 0 (one mesh)."""
    m = int(0)
    if per_row > 0:
        m = rows[i // per_row]
    return m


@wp.func
def mesh_of_point(meshes: wp.array(dtype=wp.uint64), rows: wp.array(dtype=wp.int32), per_row: int, i: int):
    """The mesh id of flat point i (:func:`mesh_index`)."""
    return meshes[mesh_index(rows, per_row, i)]


@wp.func
def distance_bounds(values: wp.array(dtype=float), offset: wp.array(dtype=wp.int32), dims: wp.array(dtype=wp.vec3i),
                    spacing: wp.array(dtype=float), lower: wp.array(dtype=wp.vec3), m: int, p: wp.vec3):
    """(lo, hi) with lo <= s(p) <= hi for mesh m's signed distance s, from its grid (first node at ``lower[m]``,
    the mesh's box corner): s(n) -/+ (|p - n| + GRID_TOL) for the nearest node n (``grids.py``); (-MAX_DIST,
    MAX_DIST) where the grid gives none (near a hole, or no grid)."""
    s_n, r_n = nearest_node(values, offset[m], dims[m], spacing[m], lower[m], p)
    lo = float(-MAX_DIST)
    hi = float(MAX_DIST)
    if s_n > NO_BOUND:
        lo = s_n - r_n - GRID_TOL
        hi = s_n + r_n + GRID_TOL
    return lo, hi


@wp.func
def closest_with_sign(mesh: wp.uint64, p: wp.vec3, max_dist: float, known: float):
    """(found, sign, face, u, v): p's closest surface point within ``max_dist`` and the sign of its signed
    distance (-1 inside). ``known`` = +1 / -1 where the sign is already proven (a grid's bound): only the closest
    point is queried (Warp's winding-number query finds the same one first, then adds the winding number, so
    the bits are the same); 0: the winding number decides.

    Any ``max_dist`` above p's distance gives the same point, bit for bit: Warp's search visits the BVH
    depth first, nearer child first, and prunes a box only when it is farther than the best so far (or than
    ``max_dist``), so a smaller bound drops only boxes that hold no closer face, and the first closest face
    found is the same; a tight bound (a grid's) saves the visits of the far boxes."""
    if known != 0.0:
        c = wp.mesh_query_point_no_sign(mesh, p, max_dist)
        return c.result, known, c.face, c.u, c.v
    r = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist)
    return r.result, wp.where(r.sign < 0.0, -1.0, 1.0), r.face, r.u, r.v


@wp.func
def known_sign(lo: float, hi: float):
    """The sign that bounds lo <= s <= hi (``distance_bounds``) prove: -1 or +1, 0 where they straddle 0."""
    k = float(0.0)
    if hi < 0.0:
        k = -1.0
    elif lo > 0.0:
        k = 1.0
    return k


@wp.func
def signed_distance_known(mesh: wp.uint64, p: wp.vec3, known: float, radius: float):
    """Signed distance of p (negative inside; MAX_DIST, kept only beyond the search radius) and its gradient,
    the sign ``known`` or, for 0, from the winding number (:func:`closest_with_sign`), searched within ``radius``
    (at least |s(p)|, e.g. a grid's bound, else MAX_DIST)."""
    d = float(MAX_DIST)
    g = wp.vec3(0.0)
    found, s, face, u, v = closest_with_sign(mesh, p, radius, known)
    if found:
        d, g = distance_and_gradient(mesh, p, face, u, v, s)
        d = s * d
    return d, g


@wp.kernel
def signed_distance_kernel(
    meshes: wp.array(dtype=wp.uint64),
    rows: wp.array(dtype=wp.int32),
    per_row: int,
    order: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    dist: wp.array(dtype=float),
    grad: wp.array(dtype=wp.vec3),
):
    i = order[wp.tid()]
    d, g = signed_distance_known(mesh_of_point(meshes, rows, per_row, i), points[i], 0.0, MAX_DIST)
    dist[i] = d
    grad[i] = g


@wp.kernel
def refined_grid_kernel(
    mesh: wp.uint64,
    coarse: wp.array(dtype=float),
    coarse_dims: wp.vec3i,
    coarse_spacing: float,
    lower: wp.vec3,
    nodes: wp.array(dtype=wp.vec3),
    dist: wp.array(dtype=float),
):
    """dist[i] = signed distance at node i, its sign and search radius from the coarse grid's bound where it proves
    them (``distance_bounds``), else from the winding number: ``signed_distance_kernel``'s value, bit for bit."""
    i = wp.tid()
    p = nodes[i]
    s_n, r_n = nearest_node(coarse, 0, coarse_dims, coarse_spacing, lower, p)
    known = float(0.0)
    radius = float(MAX_DIST)
    if s_n > NO_BOUND:
        known = known_sign(s_n - r_n - GRID_TOL, s_n + r_n + GRID_TOL)
        if known != 0.0:
            radius = wp.abs(s_n) + r_n + 2.0 * GRID_TOL
    d, g = signed_distance_known(mesh, p, known, radius)
    if d == MAX_DIST and known != 0.0:   # (a bound too tight by rounding: the full query)
        d, g = signed_distance_known(mesh, p, 0.0, MAX_DIST)
    dist[i] = d


@wp.kernel
def near_signed_distance_kernel(
    meshes: wp.array(dtype=wp.uint64),
    lowers: wp.array(dtype=wp.vec3),
    uppers: wp.array(dtype=wp.vec3),
    rows: wp.array(dtype=wp.int32),
    per_row: int,
    grid: wp.array(dtype=float),
    grid_offset: wp.array(dtype=wp.int32),
    grid_dims: wp.array(dtype=wp.vec3i),
    grid_spacing: wp.array(dtype=float),
    radius: wp.array(dtype=float),
    row_len: int,
    order: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    dist: wp.array(dtype=float),
    grad: wp.array(dtype=wp.vec3),
):
    """``signed_distance_kernel`` for the points within ``radius[i // row_len]`` of their mesh; a point that its
    mesh's box or grid proves farther away gets MAX_DIST and a zero gradient without a BVH query, as a point
    beyond the search radius does, and one whose sign the grid proves skips the winding number."""
    i = order[wp.tid()]
    m = mesh_index(rows, per_row, i)
    p = points[i]
    d = float(MAX_DIST)
    g = wp.vec3(0.0)
    r = radius[i // row_len]
    if box_distance(p, lowers[m], uppers[m]) <= r:
        lo, hi = distance_bounds(grid, grid_offset, grid_dims, grid_spacing, lowers, m, p)
        if lo <= r:
            d, g = signed_distance_known(meshes[m], p, known_sign(lo, hi), wp.max(-lo, hi))
    dist[i] = d
    grad[i] = g


@wp.kernel
def depth_kernel(
    meshes: wp.array(dtype=wp.uint64),
    lowers: wp.array(dtype=wp.vec3),
    uppers: wp.array(dtype=wp.vec3),
    rows: wp.array(dtype=wp.int32),
    per_row: int,
    grid: wp.array(dtype=float),
    grid_offset: wp.array(dtype=wp.int32),
    grid_dims: wp.array(dtype=wp.vec3i),
    grid_spacing: wp.array(dtype=float),
    order: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    dist: wp.array(dtype=float),
    grad: wp.array(dtype=wp.vec3),
):
    """dist[i] = max(0, -sdf(points[i])), the depth inside the mesh (E_pho's per-point term, Eq. 2), and its
    gradient; a point outside its mesh's bounding box, or that its grid proves outside, is outside the mesh
    (depth 0) without a BVH query, and one that the grid proves inside skips the winding number. Equal, bit
    for bit, to ``signed_distance_kernel``'s value negated and clamped at 0."""
    i = order[wp.tid()]
    m = mesh_index(rows, per_row, i)
    p = points[i]
    d = float(0.0)
    g = wp.vec3(0.0)
    if in_box(p, lowers[m], uppers[m]):
        lo, hi = distance_bounds(grid, grid_offset, grid_dims, grid_spacing, lowers, m, p)
        if lo <= 0.0:
            s, ds = signed_distance_known(meshes[m], p, known_sign(lo, hi), wp.max(-lo, hi))
            if s < 0.0:
                d = -s
                g = -ds
    dist[i] = d
    grad[i] = g


@wp.kernel
def unsigned_distance_kernel(
    meshes: wp.array(dtype=wp.uint64),
    rows: wp.array(dtype=wp.int32),
    per_row: int,
    order: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    dist: wp.array(dtype=float),
    grad: wp.array(dtype=wp.vec3),
):
    i = order[wp.tid()]
    mesh = mesh_of_point(meshes, rows, per_row, i)
    p = points[i]
    d = float(MAX_DIST)
    g = wp.vec3(0.0)
    q = wp.mesh_query_point_no_sign(mesh, p, MAX_DIST)
    if q.result:
        d, g = distance_and_gradient(mesh, p, q.face, q.u, q.v, 1.0)
    dist[i] = d
    grad[i] = g


@wp.kernel
def closest_point_kernel(
    meshes: wp.array(dtype=wp.uint64),
    rows: wp.array(dtype=wp.int32),
    per_row: int,
    points: wp.array(dtype=wp.vec3),
    closest: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    mesh = mesh_of_point(meshes, rows, per_row, i)
    c = points[i]  # kept only beyond the search radius
    n = wp.vec3(0.0)
    q = wp.mesh_query_point_no_sign(mesh, c, MAX_DIST)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        n = wp.mesh_eval_face_normal(mesh, q.face)
    closest[i] = c
    normal[i] = n


@wp.kernel
def ray_hit_kernel(
    mesh: wp.uint64,
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    hit: wp.array(dtype=wp.vec3),
    t: wp.array(dtype=float),
):
    """First hit along the normalised direction; a miss (or a zero direction) gives t = inf, hit = origin."""
    i = wp.tid()
    o = origins[i]
    length = wp.length(directions[i])
    t_hit = float(wp.inf)
    h = o
    if length > 0.0:
        d = directions[i] / length
        r = wp.mesh_query_ray(mesh, o, d, MAX_DIST)
        if r.result:
            t_hit = r.t
            h = o + r.t * d
    hit[i] = h
    t[i] = t_hit


@wp.kernel
def penetration_energy_kernel(
    mesh: wp.uint64,
    lower: wp.vec3,
    upper: wp.vec3,
    max_dist: float,
    order: wp.array(dtype=wp.int32),
    points: wp.array2d(dtype=wp.vec3),
    energy: wp.array(dtype=float),
    grad: wp.array2d(dtype=wp.vec3),
):
    """E_pho[b] += depth of points[b, n] if inside (Eq. 2); grad = d depth / d point (0 outside).

    One thread per point, taken in ``order`` (flat indices b * N + n); points outside the mesh's
    bounding box are culled without a BVH query; ``energy`` must be zeroed.
    """
    i = order[wp.tid()]
    b = i // points.shape[1]
    n = i - b * points.shape[1]
    p = points[b, n]
    g = wp.vec3(0.0)
    if in_box(p, lower, upper):
        q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist)
        if q.result and q.sign < 0.0:
            d, outward = distance_and_gradient(mesh, p, q.face, q.u, q.v, -1.0)
            wp.atomic_add(energy, b, d)
            g = -outward
    grad[b, n] = g


def _launch(kernel, tri: TriMesh, dim, inputs, outputs, stream):
    wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=tri.mesh.device, stream=stream)


@dataclass
class MeshSet:
    """Several Warp meshes addressed by index in one launch: ``ids`` (M,) uint64 mesh ids on their device.
    The meshes stay owned by their :class:`TriMesh` (keep those alive)."""

    ids: wp.array
    device: object
    lowers: wp.array = None  # (M,) vec3: each mesh's axis-aligned box
    uppers: wp.array = None
    grid: MeshGrids = None   # each mesh's signed-distance grid


def mesh_set(tris: list[TriMesh]) -> MeshSet:
    """The meshes ``tris`` (one device) as one indexable set; mesh k is ``tris[k]``."""
    if not tris:
        raise ValueError("mesh set: needs at least one mesh")
    device = tris[0].mesh.device
    if any(t.mesh.device != device for t in tris):
        raise ValueError("mesh set: all meshes must live on one device")
    return MeshSet(wp.array(np.array([t.mesh.id for t in tris], dtype=np.uint64), dtype=wp.uint64, device=device),
                   device, wp.array(np.array([tuple(t.lower) for t in tris], np.float32), dtype=wp.vec3, device=device),
                   wp.array(np.array([tuple(t.upper) for t in tris], np.float32), dtype=wp.vec3, device=device),
                   _grids([t.grid.values.numpy() for t in tris], [t.grid.dims.numpy()[0] for t in tris],
                          [t.grid.spacing.numpy()[0] for t in tris], device))


def _addressing(meshes, rows, per_row):
    """(mesh ids, rows, per_row, device) of one :class:`TriMesh` (every point on mesh 0) or of a
    :class:`MeshSet` with the mesh of each row of ``per_row`` points."""
    if isinstance(meshes, TriMesh):
        return meshes.ids, meshes.rows, 0, meshes.mesh.device
    if rows is None or per_row <= 0:
        raise ValueError("mesh set: needs rows (the mesh of each row) and per_row > 0")
    return meshes.ids, rows, per_row, meshes.device


def _grid_inputs(grid: MeshGrids) -> list:
    return [grid.values, grid.offset, grid.dims, grid.spacing]


def _distance(kernel, meshes, rows, per_row, points, order, dist, grad, stream):
    ids, rows, per_row, device = _addressing(meshes, rows, per_row)
    wp.launch(kernel, dim=points.shape[0], inputs=[ids, rows, per_row, order, points], outputs=[dist, grad],
              device=device, stream=stream)


def signed_distance(meshes, points, order, dist, grad, stream=None, rows=None, per_row: int = 0):
    """dist[i] = signed distance of points[i] (negative inside), grad[i] = its gradient.

    ``meshes``: one :class:`TriMesh`, or a :class:`MeshSet` with ``rows`` (B,) int32, the mesh of each row of
    ``per_row`` consecutive points (point i is on mesh ``rows[i // per_row]``: several objects in one launch).
    ``order`` (int32, a permutation of the point indices) only sets the processing order (see morton.py).
    """
    _distance(signed_distance_kernel, meshes, rows, per_row, points, order, dist, grad, stream)


def depth(meshes, points, order, dist, grad, stream=None, rows=None, per_row: int = 0):
    """dist[i] = depth of points[i] inside its mesh, max(0, -signed distance), grad[i] = its gradient; points
    that the mesh's box or grid proves outside cost no BVH query (``meshes``, ``rows``, ``per_row`` and ``order`` as in
    :func:`signed_distance`)."""
    ids, rows, per_row, device = _addressing(meshes, rows, per_row)
    wp.launch(depth_kernel, dim=points.shape[0],
              inputs=[ids, meshes.lowers, meshes.uppers, rows, per_row, *_grid_inputs(meshes.grid), order, points],
              outputs=[dist, grad], device=device, stream=stream)


def near_signed_distance(meshes, points, order, radius, row_len: int, dist, grad, stream=None, rows=None,
                         per_row: int = 0):
    """:func:`signed_distance` of the points within ``radius[i // row_len]`` (float32, one a row of ``row_len``
    points) of their mesh; the points that its box or grid proves farther get MAX_DIST and a zero gradient, with no BVH query
    (for terms that ignore distances beyond a cap). ``meshes``, ``rows``, ``per_row``, ``order``: as there."""
    ids, rows, per_row, device = _addressing(meshes, rows, per_row)
    wp.launch(near_signed_distance_kernel, dim=points.shape[0],
              inputs=[ids, meshes.lowers, meshes.uppers, rows, per_row, *_grid_inputs(meshes.grid), radius,
                      max(row_len, 1), order, points], outputs=[dist, grad], device=device, stream=stream)


def unsigned_distance(meshes, points, order, dist, grad, stream=None, rows=None, per_row: int = 0):
    """dist[i] = distance of points[i] to the surface, grad[i] = its gradient (``meshes``, ``rows``,
    ``per_row`` and ``order`` as in :func:`signed_distance`)."""
    _distance(unsigned_distance_kernel, meshes, rows, per_row, points, order, dist, grad, stream)


def closest_point(meshes, points: wp.array, closest: wp.array, normal: wp.array, stream=None, rows=None,
                  per_row: int = 0):
    """closest[i] = nearest surface point to points[i], normal[i] = that face's unit normal (``meshes``,
    ``rows`` and ``per_row`` as in :func:`signed_distance`)."""
    ids, rows, per_row, device = _addressing(meshes, rows, per_row)
    wp.launch(closest_point_kernel, dim=points.shape[0], inputs=[ids, rows, per_row, points],
              outputs=[closest, normal], device=device, stream=stream)


def ray_hit(tri: TriMesh, origins: wp.array, directions: wp.array, hit: wp.array, t: wp.array, stream=None):
    """First surface hit of each ray; t is the distance (inf on a miss, then hit = origin)."""
    _launch(ray_hit_kernel, tri, origins.shape[0], [tri.mesh.id, origins, directions], [hit, t], stream)


def penetration_energy(tri: TriMesh, points, order, energy, grad, stream=None):
    """E_pho per batch row of ``points`` (B, N) in one launch; ``energy`` (B,) must be zeroed.

    ``order`` is a permutation of the flat indices b * N + n (see morton.py).
    """
    inputs = [tri.mesh.id, tri.lower, tri.upper, tri.max_dist, order, points]
    _launch(penetration_energy_kernel, tri, points.shape[0] * points.shape[1], inputs, [energy, grad], stream)

"""Warp kernels for the depth of points inside an articulated hand, the core of E_phh
(DHAGrasp Eq. 1). No torch here.

Each link keeps its own mesh in its own frame, built once; a pose only changes the (B, L) rigid
transforms. A world point p is mapped to link l's frame as q = R^T (p - t) with (R, t) from
link_T[b, l] (the transpose, not the inverse: the function is exactly that for any matrix, so the
hand-written gradient below is exact even for non-rigid perturbations such as finite differences).
Links whose padded local box does not contain q are culled; the depth is the largest distance to
the surface over the links whose winding number says q is inside, 0 when none does.

Each link also keeps its signed distance s on a grid of step h over its box, computed once. Away
from mesh holes s is 1-Lipschitz, so for the nearest node n, s(n) - |q - n| <= s(q) <= s(n) + |q - n|:
when the depth bound |q - n| - s(n) cannot beat the deepest link so far (in particular, when q is
surely outside) the link is skipped, and when q is surely inside the cheaper unsigned query gives
its depth. The result is the same as without the grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .grids import GRID_TOL, NO_BOUND, holes, nearest_node  # noqa: F401  (holes: part of this module's API)
from .mesh_sdf import build_mesh, closest_with_sign, distance_and_gradient, distance_grid, in_box

BOX_PAD = 1.0e-3  # metres added to every side of a link's local bounding box before culling
GRID_SPACING = 2.0e-3  # metres between the nodes of a link's distance grid


@dataclass
class LinkMeshes:
    """L link meshes (local frames), their per-link culling boxes and distance grids, as device arrays."""

    meshes: list  # list[TriMesh], kept alive for the ids below
    ids: wp.array  # (L,) uint64 mesh ids
    lower: wp.array  # (L,) vec3, padded local box (also the grid's first node)
    upper: wp.array  # (L,) vec3
    max_dist: wp.array  # (L,) float, closest-point search radius that covers the padded box
    grid: wp.array  # (sum of node counts,) float, signed distance at the nodes, links one after another
    grid_offset: wp.array  # (L,) int32, index of link l's first node in ``grid``
    grid_dims: wp.array  # (L,) vec3i, nodes per axis
    grid_spacing: float


def build_link_meshes(link_meshes, device, name: str = "link_meshes",
                      grid_spacing: float | None = GRID_SPACING) -> LinkMeshes:
    """Validate and upload ``[(vertices (n, 3), faces (m, 3)), ...]`` given in each link's frame
    (``grid_spacing=None``: no distance grids, every link in its box is queried)."""
    if len(link_meshes) == 0:
        raise ValueError(f"{name}: need at least one link mesh")
    tris = [build_mesh(v, f, device, f"{name}[{i}]") for i, (v, f) in enumerate(link_meshes)]
    lower = np.array([tri.lower for tri in tris], dtype=np.float32) - BOX_PAD
    upper = np.array([tri.upper for tri in tris], dtype=np.float32) + BOX_PAD
    max_dist = 1.01 * np.linalg.norm(upper - lower, axis=1) + 1.0e-6
    if grid_spacing is None:
        dims = np.ones((len(tris), 3), dtype=np.int32)
        grids = [np.full(1, 2.0 * NO_BOUND, dtype=np.float32) for _ in tris]
    else:
        dims = (np.floor((upper - lower) / grid_spacing) + 2).astype(np.int32)  # last node at or past upper
        grids = [distance_grid(tri, v, f, lo, d, grid_spacing, device)
                 for tri, lo, d, (v, f) in zip(tris, lower, dims, link_meshes)]
    offset = np.concatenate([[0], np.cumsum([len(g) for g in grids])[:-1]]).astype(np.int32)
    return LinkMeshes(
        meshes=tris,
        ids=wp.array([tri.mesh.id for tri in tris], dtype=wp.uint64, device=device),
        lower=wp.array(lower, dtype=wp.vec3, device=device),
        upper=wp.array(upper, dtype=wp.vec3, device=device),
        max_dist=wp.array(max_dist.astype(np.float32), dtype=float, device=device),
        grid=wp.array(np.concatenate(grids), dtype=float, device=device),
        grid_offset=wp.array(offset, dtype=wp.int32, device=device),
        grid_dims=wp.array(dims, dtype=wp.vec3i, device=device),
        grid_spacing=float(grid_spacing or 1.0),
    )


@wp.func
def rotation(T: wp.mat44):
    return wp.mat33(T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2])


@wp.func
def translation(T: wp.mat44):
    return wp.vec3(T[0, 3], T[1, 3], T[2, 3])


@wp.kernel
def hand_bounds_kernel(
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
    hand_lower: wp.array(dtype=wp.vec3),
    hand_upper: wp.array(dtype=wp.vec3),
):
    """World box of posed hand b: the union of its links' padded local boxes, each rotated into the world."""
    b = wp.tid()
    lo = wp.vec3(1.0e30)
    hi = wp.vec3(-1.0e30)
    for l in range(lower.shape[0]):
        T = link_T[b, l]
        R = rotation(T)
        c = R @ (0.5 * (lower[l] + upper[l])) + translation(T)
        h = 0.5 * (upper[l] - lower[l])
        e = wp.vec3(
            wp.abs(R[0, 0]) * h[0] + wp.abs(R[0, 1]) * h[1] + wp.abs(R[0, 2]) * h[2],
            wp.abs(R[1, 0]) * h[0] + wp.abs(R[1, 1]) * h[1] + wp.abs(R[1, 2]) * h[2],
            wp.abs(R[2, 0]) * h[0] + wp.abs(R[2, 1]) * h[1] + wp.abs(R[2, 2]) * h[2],
        )
        lo = wp.min(lo, c - e)
        hi = wp.max(hi, c + e)
    hand_lower[b] = lo
    hand_upper[b] = hi


@wp.func
def point_depth(
    ids: wp.array(dtype=wp.uint64),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    max_dist: wp.array(dtype=float),
    grid: wp.array(dtype=float),
    grid_offset: wp.array(dtype=wp.int32),
    grid_dims: wp.array(dtype=wp.vec3i),
    grid_spacing: float,
    cull: int,
    link_T: wp.array2d(dtype=wp.mat44),
    b: int,
    p: wp.vec3,
    floor: float,
):
    """(depth, deepest link or -1, d depth / dq in that link's frame) of world point p in hand b, counted only
    where deeper than ``floor`` (>= 0; else (floor, -1, 0)): a link whose grid bound cannot beat the floor is not
    queried, so a caller after the largest depth of many points may pass the largest found so far.

    The per-point body of ``hand_depth_kernel`` (the caller does the whole-hand box cull)."""
    best = float(floor)
    best_link = int(-1)
    best_grad = wp.vec3(0.0)
    for l in range(ids.shape[0]):
        T = link_T[b, l]
        q = wp.transpose(rotation(T)) @ (p - translation(T))
        if cull == 0 or in_box(q, lower[l], upper[l]):
            known = float(0.0)  # -1: the grid proves q inside, so the closest point alone suffices
            skip = False
            radius = max_dist[l]
            if cull != 0:
                s_n, r_n = nearest_node(grid, grid_offset[l], grid_dims[l], grid_spacing, lower[l], q)
                if s_n > NO_BOUND:  # not near a hole
                    if r_n - s_n + GRID_TOL <= best:  # depth(q) <= r_n - s_n cannot beat best
                        skip = True
                    if s_n + r_n < -GRID_TOL:
                        known = -1.0
                    # |s(q)| <= |s_n| + r_n: the closest point lies within that radius, and the BVH search starts
                    # from it instead of the box's diagonal (the same point: see mesh_sdf.closest_with_sign)
                    radius = wp.min(radius, wp.abs(s_n) + r_n + GRID_TOL)
            if not skip:
                found, sign, face, u, v = closest_with_sign(ids[l], q, radius, known)
                if found and sign < 0.0:
                    d, outward = distance_and_gradient(ids[l], q, face, u, v, -1.0)
                    if d > best:
                        best = d
                        best_link = l
                        best_grad = -outward
    return best, best_link, best_grad


@wp.kernel
def hand_depth_kernel(
    ids: wp.array(dtype=wp.uint64),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    max_dist: wp.array(dtype=float),
    grid: wp.array(dtype=float),
    grid_offset: wp.array(dtype=wp.int32),
    grid_dims: wp.array(dtype=wp.vec3i),
    grid_spacing: float,
    cull: int,
    hand_lower: wp.array(dtype=wp.vec3),
    hand_upper: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    points: wp.array2d(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
    depth: wp.array2d(dtype=float),
    link: wp.array2d(dtype=wp.int32),
    grad_local: wp.array2d(dtype=wp.vec3),
):
    """depth[b, n] = max over links containing the point of its distance to that link's surface.

    Also writes the deepest link (-1 if none) and d depth / dq in that link's frame. One thread per
    point, taken in ``order`` (flat indices b * N + n, see morton.py). With culling, a point outside
    the whole hand's world box skips the link loop, and a link whose grid bound cannot beat the
    current best skips its query (``point_depth``).
    """
    i = order[wp.tid()]
    b = i // points.shape[1]
    n = i - b * points.shape[1]
    p = points[b, n]
    best = float(0.0)
    best_link = int(-1)
    best_grad = wp.vec3(0.0)
    if cull == 0 or in_box(p, hand_lower[b], hand_upper[b]):
        best, best_link, best_grad = point_depth(ids, lower, upper, max_dist, grid, grid_offset, grid_dims,
                                                 grid_spacing, cull, link_T, b, p, 0.0)
    depth[b, n] = best
    link[b, n] = best_link
    grad_local[b, n] = best_grad


@wp.func
def link_gradient(p: wp.vec3, T: wp.mat44, g: wp.vec3):
    """(dp, dT) of q = R^T (p - t) for d loss / dq = g: dp = R g, dR = (p - t) g^T, dt = -R g."""
    gp = rotation(T) @ g
    dR = wp.outer(p - translation(T), g)
    # fmt: off
    dT = wp.mat44(
        dR[0, 0], dR[0, 1], dR[0, 2], -gp[0],
        dR[1, 0], dR[1, 1], dR[1, 2], -gp[1],
        dR[2, 0], dR[2, 1], dR[2, 2], -gp[2],
        0.0, 0.0, 0.0, 0.0,
    )
    # fmt: on
    return gp, dT


@wp.kernel
def hand_depth_backward_kernel(
    points: wp.array2d(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
    link: wp.array2d(dtype=wp.int32),
    grad_local: wp.array2d(dtype=wp.vec3),
    grad_depth: wp.array2d(dtype=float),
    grad_points: wp.array2d(dtype=wp.vec3),
):
    """grad_points[b, n]: the chain rule through q = R^T (p - t) (``link_gradient``; 0 for a point in no link)."""
    b, n = wp.tid()
    l = link[b, n]
    gp = wp.vec3(0.0)
    if l >= 0:
        gp, dT = link_gradient(points[b, n], link_T[b, l], grad_local[b, n] * grad_depth[b, n])
    grad_points[b, n] = gp


@wp.kernel
def hand_depth_link_gradient_kernel(
    points: wp.array2d(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
    link: wp.array2d(dtype=wp.int32),
    grad_local: wp.array2d(dtype=wp.vec3),
    grad_depth: wp.array2d(dtype=float),
    grad_T: wp.array2d(dtype=wp.mat44),
):
    """grad_T[b, l] += the sum over pair b's points in link l of their dT, added in point order by one thread per
    (pair, link): no atomics, so the same bits on every run (the GPU's launch)."""
    b, l = wp.tid()
    T = link_T[b, l]
    acc = grad_T[b, l]
    for n in range(points.shape[1]):
        if link[b, n] == l:
            gp, dT = link_gradient(points[b, n], T, grad_local[b, n] * grad_depth[b, n])
            acc = acc + dT
    grad_T[b, l] = acc


@wp.kernel
def hand_depth_pair_gradient_kernel(
    points: wp.array2d(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
    link: wp.array2d(dtype=wp.int32),
    grad_local: wp.array2d(dtype=wp.vec3),
    grad_depth: wp.array2d(dtype=float),
    grad_T: wp.array2d(dtype=wp.mat44),
):
    """The sums of ``hand_depth_link_gradient_kernel``, one thread per pair visiting its points once (the CPU's
    launch: no pass over the points per link); each link's sum in the same order, so the same bits."""
    b = wp.tid()
    for n in range(points.shape[1]):
        l = link[b, n]
        if l >= 0:
            gp, dT = link_gradient(points[b, n], link_T[b, l], grad_local[b, n] * grad_depth[b, n])
            grad_T[b, l] = grad_T[b, l] + dT


def hand_depth(links: LinkMeshes, points, order, link_T, depth, link, grad_local, cull: bool = True, stream=None,
               hand_lower=None, hand_upper=None):
    """Depth of points (B, N) inside the hand posed by link_T (B, L); see ``hand_depth_kernel``. ``hand_lower`` /
    ``hand_upper`` (B,) vec3: scratch for the posed hands' world boxes (allocated here if not given; a caller
    whose launches are captured into a CUDA graph passes its own, so that the call allocates nothing)."""
    device = links.ids.device
    if hand_lower is None or hand_upper is None:
        hand_lower = wp.empty(points.shape[0], dtype=wp.vec3, device=device)
        hand_upper = wp.empty(points.shape[0], dtype=wp.vec3, device=device)
    if cull:
        wp.launch(hand_bounds_kernel, dim=points.shape[0], inputs=[links.lower, links.upper, link_T],
                  outputs=[hand_lower, hand_upper], device=device, stream=stream)
    wp.launch(
        hand_depth_kernel,
        dim=points.shape[0] * points.shape[1],
        inputs=[links.ids, links.lower, links.upper, links.max_dist, links.grid, links.grid_offset, links.grid_dims,
                links.grid_spacing, int(cull), hand_lower, hand_upper, order, points, link_T],
        outputs=[depth, link, grad_local],
        device=links.ids.device,
        stream=stream,
    )


def hand_depth_backward(links: LinkMeshes, points, link_T, link, grad_local, grad_depth, grad_points, grad_T,
                        stream=None):
    """Gradients of sum(grad_depth * depth) w.r.t. points and link_T (added to ``grad_T``, zeroed by the caller).
    Deterministic: no float atomics (each link's sum runs in point order, ``hand_depth_link_gradient_kernel``)."""
    wp.launch(
        hand_depth_backward_kernel,
        dim=points.shape,
        inputs=[points, link_T, link, grad_local, grad_depth],
        outputs=[grad_points],
        device=links.ids.device,
        stream=stream,
    )
    cpu = links.ids.device.is_cpu   # one thread a pair there; one a (pair, link) on a GPU: the same sums
    wp.launch(
        hand_depth_pair_gradient_kernel if cpu else hand_depth_link_gradient_kernel,
        dim=link_T.shape[0] if cpu else link_T.shape,
        inputs=[points, link_T, link, grad_local, grad_depth],
        outputs=[grad_T],
        device=links.ids.device,
        stream=stream,
    )

"""Warp kernels of the full-geometry acceptance test: the deepest of a dense point set of a posed
hand in the object or in the other hand, and of the object's dense points in a hand, one number per
pair (DHAGrasp's depth threshold, Sec. III-B, checked on the whole surface). No torch here.

Hand points are given once, in their links' frames (``local`` (N,), ``point_link`` (N,)); pair b
poses them with ``link_T[b]``. A first kernel marks the (pair, link) boxes that can reach the
target (the object's box or the other hand's world box); points of the other links cost one read.
Object points are given once for the unit-scale object; pair b's object is that mesh times
``scale[b]`` (sdf_s(p) = s sdf_1(p / s)). Depths are >= 0 and reduced with ``atomic_max`` into
``depth`` (B,), which the caller zeroes. With ``prune``, a point's link queries are skipped where its
grid bound cannot beat the pair's deepest point found so far (``depth[b]``, read as it grows, a hair
below it so that the rounding of a scaled depth cannot matter): the maxima are the same, fewer points
are queried. With ``stop`` as well, a pair whose depth already exceeds ``stop`` queries no more points: a
depth up to ``stop`` is the same maximum, one above it a lower bound of it (still above ``stop``), so
the verdict depth <= stop is the same.
"""

from __future__ import annotations

import warp as wp

from .hand_sdf import LinkMeshes, hand_bounds_kernel, point_depth, rotation, translation
from .mesh_sdf import in_box

PRUNE_SLACK = 1.0 - 1.0e-6  # the floor a pruned query must beat: a hair below the pair's depth so far
NO_STOP = 1.0e30  # ``stop`` when every depth is wanted exactly


@wp.func
def depth_floor(prune: int, depth: wp.array(dtype=float), b: int, unit: float):
    """The depth (in the queried mesh's units: the world's divided by ``unit``) a point must beat to matter."""
    f = float(0.0)
    if prune != 0:
        f = depth[b] * PRUNE_SLACK / unit
    return f


@wp.func
def stopped(prune: int, stop: float, depth: wp.array(dtype=float), b: int):
    """Whether pair b's depth is already above ``stop`` (world units), so that no more of its points matter."""
    return prune != 0 and depth[b] > stop


@wp.func
def boxes_overlap(lo_a: wp.vec3, hi_a: wp.vec3, lo_b: wp.vec3, hi_b: wp.vec3):
    return (lo_a[0] <= hi_b[0] and lo_b[0] <= hi_a[0] and lo_a[1] <= hi_b[1] and lo_b[1] <= hi_a[1]
            and lo_a[2] <= hi_b[2] and lo_b[2] <= hi_a[2])


@wp.kernel
def link_reach_kernel(
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
    target_lower: wp.array(dtype=wp.vec3),
    target_upper: wp.array(dtype=wp.vec3),
    reach: wp.array2d(dtype=wp.int32),
):
    """reach[b, l] = 1 when link l's local box, posed by link_T[b, l], overlaps pair b's target box."""
    b, l = wp.tid()
    T = link_T[b, l]
    R = rotation(T)
    c = R @ (0.5 * (lower[l] + upper[l])) + translation(T)
    h = 0.5 * (upper[l] - lower[l])
    e = wp.vec3(
        wp.abs(R[0, 0]) * h[0] + wp.abs(R[0, 1]) * h[1] + wp.abs(R[0, 2]) * h[2],
        wp.abs(R[1, 0]) * h[0] + wp.abs(R[1, 1]) * h[1] + wp.abs(R[1, 2]) * h[2],
        wp.abs(R[2, 0]) * h[0] + wp.abs(R[2, 1]) * h[1] + wp.abs(R[2, 2]) * h[2],
    )
    reach[b, l] = wp.where(boxes_overlap(c - e, c + e, target_lower[b], target_upper[b]), 1, 0)


@wp.kernel
def object_frames_kernel(lower: wp.vec3, upper: wp.vec3, scale: wp.array(dtype=float),
                         out_lower: wp.array(dtype=wp.vec3), out_upper: wp.array(dtype=wp.vec3),
                         frame: wp.array2d(dtype=wp.mat44)):
    """Pair b's scaled object: its world box and the one-"link" frame diag(1/s) that maps world to unit scale."""
    b = wp.tid()
    s = scale[b]
    out_lower[b] = s * lower
    out_upper[b] = s * upper
    r = 1.0 / s
    frame[b, 0] = wp.mat44(r, 0.0, 0.0, 0.0, 0.0, r, 0.0, 0.0, 0.0, 0.0, r, 0.0, 0.0, 0.0, 0.0, 1.0)


@wp.kernel
def hand_points_in_object_kernel(
    ids: wp.array(dtype=wp.uint64),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    max_dist: wp.array(dtype=float),
    grid: wp.array(dtype=float),
    grid_offset: wp.array(dtype=wp.int32),
    grid_dims: wp.array(dtype=wp.vec3i),
    grid_spacing: float,
    frame: wp.array2d(dtype=wp.mat44),
    scale: wp.array(dtype=float),
    local: wp.array(dtype=wp.vec3),
    point_link: wp.array(dtype=wp.int32),
    link_T: wp.array2d(dtype=wp.mat44),
    reach: wp.array2d(dtype=wp.int32),
    prune: int,
    stop: float,
    depth: wp.array(dtype=float),
):
    """depth[b] = max(depth[b], depth of hand point n posed by pair b in pair b's scaled object).

    The object is a one-link ``LinkMeshes`` at unit scale (its distance grid skips the points that
    are surely outside); ``frame[b, 0]`` = diag(1/s) maps the world to it, depths scale back by s."""
    b, n = wp.tid()
    l = point_link[n]
    if reach[b, l] == 0 or stopped(prune, stop, depth, b):
        return
    T = link_T[b, l]
    p = rotation(T) @ local[n] + translation(T)
    d, k, g = point_depth(ids, lower, upper, max_dist, grid, grid_offset, grid_dims, grid_spacing, 1, frame, b, p,
                          depth_floor(prune, depth, b, scale[b]))
    if k >= 0:
        wp.atomic_max(depth, b, d * scale[b])


@wp.kernel
def hand_points_in_hand_kernel(
    ids: wp.array(dtype=wp.uint64),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    max_dist: wp.array(dtype=float),
    grid: wp.array(dtype=float),
    grid_offset: wp.array(dtype=wp.int32),
    grid_dims: wp.array(dtype=wp.vec3i),
    grid_spacing: float,
    other_T: wp.array2d(dtype=wp.mat44),
    other_lower: wp.array(dtype=wp.vec3),
    other_upper: wp.array(dtype=wp.vec3),
    local: wp.array(dtype=wp.vec3),
    point_link: wp.array(dtype=wp.int32),
    link_T: wp.array2d(dtype=wp.mat44),
    reach: wp.array2d(dtype=wp.int32),
    prune: int,
    stop: float,
    depth: wp.array(dtype=float),
):
    """depth[b] = max(depth[b], depth of hand point n (posed by link_T[b]) in the other hand (other_T[b]))."""
    b, n = wp.tid()
    l = point_link[n]
    if reach[b, l] == 0 or stopped(prune, stop, depth, b):
        return
    T = link_T[b, l]
    p = rotation(T) @ local[n] + translation(T)
    if in_box(p, other_lower[b], other_upper[b]):
        d, k, g = point_depth(ids, lower, upper, max_dist, grid, grid_offset, grid_dims, grid_spacing, 1,
                              other_T, b, p, depth_floor(prune, depth, b, 1.0))
        if k >= 0:
            wp.atomic_max(depth, b, d)


@wp.kernel
def object_points_in_hand_kernel(
    ids: wp.array(dtype=wp.uint64),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    max_dist: wp.array(dtype=float),
    grid: wp.array(dtype=float),
    grid_offset: wp.array(dtype=wp.int32),
    grid_dims: wp.array(dtype=wp.vec3i),
    grid_spacing: float,
    link_T: wp.array2d(dtype=wp.mat44),
    hand_lower: wp.array(dtype=wp.vec3),
    hand_upper: wp.array(dtype=wp.vec3),
    points: wp.array(dtype=wp.vec3),
    scale: wp.array(dtype=float),
    prune: int,
    stop: float,
    depth: wp.array(dtype=float),
):
    """depth[b] = max(depth[b], depth of unit-object point m, scaled by scale[b], in hand b)."""
    b, m = wp.tid()
    p = scale[b] * points[m]
    if in_box(p, hand_lower[b], hand_upper[b]) and not stopped(prune, stop, depth, b):
        d, k, g = point_depth(ids, lower, upper, max_dist, grid, grid_offset, grid_dims, grid_spacing, 1,
                              link_T, b, p, depth_floor(prune, depth, b, 1.0))
        if k >= 0:
            wp.atomic_max(depth, b, d)


def _links_inputs(links: LinkMeshes):
    return [links.ids, links.lower, links.upper, links.max_dist, links.grid, links.grid_offset, links.grid_dims,
            links.grid_spacing]


def hand_box(links: LinkMeshes, link_T, stream=None):
    """World boxes (lower (B,), upper (B,)) of the hands posed by link_T (B, L)."""
    device = links.ids.device
    lo = wp.empty(link_T.shape[0], dtype=wp.vec3, device=device)
    hi = wp.empty(link_T.shape[0], dtype=wp.vec3, device=device)
    wp.launch(hand_bounds_kernel, dim=link_T.shape[0], inputs=[links.lower, links.upper, link_T], outputs=[lo, hi],
              device=device, stream=stream)
    return lo, hi


def _reach(links: LinkMeshes, link_T, target_lower, target_upper, stream):
    device = links.ids.device
    reach = wp.empty(link_T.shape, dtype=wp.int32, device=device)
    wp.launch(link_reach_kernel, dim=link_T.shape, inputs=[links.lower, links.upper, link_T, target_lower,
                                                           target_upper], outputs=[reach], device=device,
              stream=stream)
    return reach


def _stop(stop: float | None) -> float:
    return NO_STOP if stop is None else float(stop)


def hand_in_object(obj: LinkMeshes, scale, links: LinkMeshes, local, point_link, link_T, depth, stream=None,
                   prune: bool = True, stop: float | None = None):
    """depth (B,) = max(depth, deepest of the hand's points (posed by link_T (B, L)) in the object at scale (B,)).

    ``obj``: the unit-scale object as a one-link ``LinkMeshes`` (``hand_sdf.build_link_meshes``)."""
    device = links.ids.device
    B = link_T.shape[0]
    lo = wp.empty(B, dtype=wp.vec3, device=device)
    hi = wp.empty(B, dtype=wp.vec3, device=device)
    frame = wp.empty((B, 1), dtype=wp.mat44, device=device)
    box = obj.lower.numpy()[0], obj.upper.numpy()[0]
    wp.launch(object_frames_kernel, dim=B, inputs=[wp.vec3(*box[0]), wp.vec3(*box[1]), scale],
              outputs=[lo, hi, frame], device=device, stream=stream)
    reach = _reach(links, link_T, lo, hi, stream)
    wp.launch(hand_points_in_object_kernel, dim=(B, local.shape[0]),
              inputs=_links_inputs(obj) + [frame, scale, local, point_link, link_T, reach, int(prune), _stop(stop)],
              outputs=[depth], device=device, stream=stream)


def hand_in_hand(other: LinkMeshes, other_T, links: LinkMeshes, local, point_link, link_T, depth, stream=None,
                 prune: bool = True, stop: float | None = None):
    """depth (B,) = max(depth, deepest of the hand's points (posed by link_T) in the other hand (other_T))."""
    lo, hi = hand_box(other, other_T, stream)
    reach = _reach(links, link_T, lo, hi, stream)
    wp.launch(hand_points_in_hand_kernel, dim=(link_T.shape[0], local.shape[0]),
              inputs=_links_inputs(other) + [other_T, lo, hi, local, point_link, link_T, reach, int(prune),
                                             _stop(stop)],
              outputs=[depth], device=links.ids.device, stream=stream)


def object_in_hand(links: LinkMeshes, link_T, points, scale, depth, stream=None, prune: bool = True,
                   stop: float | None = None):
    """depth (B,) = max(depth, deepest of the unit object's points (M,) times scale (B,) in the hand (link_T))."""
    lo, hi = hand_box(links, link_T, stream)
    wp.launch(object_points_in_hand_kernel, dim=(link_T.shape[0], points.shape[0]),
              inputs=_links_inputs(links) + [link_T, lo, hi, points, scale, int(prune), _stop(stop)], outputs=[depth],
              device=links.ids.device, stream=stream)

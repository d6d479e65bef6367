"""Warp kernel for the nearest point of an articulated hand to query points (contact maps). No torch here."""

import warp as wp

from .hand_sdf import rotation, translation


@wp.func
def box_distance(q: wp.vec3, lower: wp.vec3, upper: wp.vec3):
    e = wp.max(wp.max(lower - q, q - upper), wp.vec3(0.0))
    return wp.length(e)


@wp.kernel
def nearest_hand_point_kernel(
    ids: wp.array(dtype=wp.uint64),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    reach: float,
    points: wp.array2d(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
    closest: wp.array2d(dtype=wp.vec3),
    dist: wp.array2d(dtype=float),
    link: wp.array2d(dtype=wp.int32),
):
    """Closest point (world) on the posed hand's link meshes to points[b, n] within ``reach``.

    Links are visited with a shrinking search radius and skipped when their local box is farther
    than the best distance so far; no hit gives link -1, dist = reach, closest = the point.
    """
    b, n = wp.tid()
    p = points[b, n]
    best = reach
    best_link = int(-1)
    best_point = p
    for l in range(ids.shape[0]):
        T = link_T[b, l]
        R = rotation(T)
        t = translation(T)
        q = wp.transpose(R) @ (p - t)
        if box_distance(q, lower[l], upper[l]) < best:
            r = wp.mesh_query_point_no_sign(ids[l], q, best)
            if r.result:
                c = wp.mesh_eval_position(ids[l], r.face, r.u, r.v)
                d = wp.length(q - c)
                if d < best:
                    best = d
                    best_link = l
                    best_point = R @ c + t
    closest[b, n] = best_point
    dist[b, n] = best
    link[b, n] = best_link

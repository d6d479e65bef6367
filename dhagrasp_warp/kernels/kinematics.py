"""Warp kernels for the hand's forward kinematics, pose (B, 31) -> link transforms (B, L, 4, 4), and its
gradient. No torch here.

One thread a pose walks the kinematic tree's rows (the palm, then each depth level's bodies; a row's
parent comes before it): R_r = R_parent A_r, p_r = p_parent + R_parent b_r with the body's joint motion
A_r = R0 R_j(q), b_r = t0 + R0 (a - R_j(q) a) (+ R0 u q for a slide), R_j(q) = I + sin q K + (1 - cos q) K^2
(Rodrigues about the unit axis u, K = [u]_x, a a point of the axis). The palm's world frame comes from
the pose's 6D rotation (Gram-Schmidt of its two columns, ``rotation.rot6d_to_matrix``) and translation;
a left hand's palm-frame links are mirrored, [M R M, M p] with M = diag(``mirror``).

The backward kernel is the same walk in reverse, by hand (no atomics, one thread a pose), so a pose's
transforms and gradient depend on that pose alone, whatever batch it is in: the same bits in a batch
of one and of thousands (torch's batched matrix products pick their kernels by the batch's shape).
"""

from __future__ import annotations

import warp as wp


@wp.struct
class HandTree:
    """A hand's kinematic tree as the kernels read it: per FK row (the palm, then each depth level's bodies) its
    body and parent row; per body its joint (index into the pose's joints, -1 for none, and reference angle),
    hinge / slide flags, rest frame (rot0, pos0), joint axis u and a point of it, K = [u]_x and K^2; per link its
    row; the left hand's mirror diagonal (``mirror_on`` 0: the right hand)."""

    row_body: wp.array(dtype=wp.int32)
    parent_row: wp.array(dtype=wp.int32)
    jidx: wp.array(dtype=wp.int32)
    jref: wp.array(dtype=float)
    hinge: wp.array(dtype=wp.int32)
    slide: wp.array(dtype=wp.int32)
    rot0: wp.array(dtype=wp.mat33)
    pos0: wp.array(dtype=wp.vec3)
    axis: wp.array(dtype=wp.vec3)
    jpos: wp.array(dtype=wp.vec3)
    K: wp.array(dtype=wp.mat33)
    K2: wp.array(dtype=wp.mat33)
    link_row: wp.array(dtype=wp.int32)
    mirror: wp.vec3
    mirror_on: int


@wp.func
def palm_rotation(a1: wp.vec3, a2: wp.vec3):
    """The 6D rotation's matrix, columns b1 = a1 / |a1|, b2 = GS(a2 against b1), b3 = b1 x b2."""
    b1 = a1 / wp.length(a1)
    a2p = a2 - wp.dot(b1, a2) * b1
    b2 = a2p / wp.length(a2p)
    b3 = wp.cross(b1, b2)
    return wp.mat33(b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2])


@wp.func
def joint_angle(pose: wp.array2d(dtype=float), b: int, j: int, ref: float):
    q = float(0.0)
    if j >= 0:
        q = pose[b, 9 + j] - ref
    return q


@wp.func
def joint_rotation(q: float, hinge: int, K: wp.mat33, K2: wp.mat33):
    Rj = wp.identity(n=3, dtype=float)
    if hinge != 0:
        Rj = Rj + wp.sin(q) * K + (1.0 - wp.cos(q)) * K2
    return Rj


@wp.func
def joint_motion(pose: wp.array2d(dtype=float), b: int, tree: HandTree, k: int):
    """(q, R_j(q), A, b) of body k at pose b: its joint's angle, the joint's rotation and the body's motion
    A = R0 R_j(q), b = t0 + R0 (a - R_j(q) a) (+ R0 u q for a slide) in its parent's frame."""
    q = joint_angle(pose, b, tree.jidx[k], tree.jref[k])
    Rj = joint_rotation(q, tree.hinge[k], tree.K[k], tree.K2[k])
    R0 = tree.rot0[k]
    a = tree.jpos[k]
    A = R0 @ Rj
    bv = tree.pos0[k] + R0 @ (a - Rj @ a)
    if tree.slide[k] != 0:
        bv = bv + R0 @ tree.axis[k] * q
    return q, Rj, A, bv


@wp.func
def mirrored(R: wp.mat33, m: wp.vec3):
    """M R M for M = diag(m)."""
    return wp.mat33(
        m[0] * R[0, 0] * m[0], m[0] * R[0, 1] * m[1], m[0] * R[0, 2] * m[2],
        m[1] * R[1, 0] * m[0], m[1] * R[1, 1] * m[1], m[1] * R[1, 2] * m[2],
        m[2] * R[2, 0] * m[0], m[2] * R[2, 1] * m[1], m[2] * R[2, 2] * m[2],
    )


@wp.kernel
def link_transforms_kernel(
    pose: wp.array2d(dtype=float),
    tree: HandTree,
    R_rows: wp.array2d(dtype=wp.mat33),
    p_rows: wp.array2d(dtype=wp.vec3),
    link_T: wp.array2d(dtype=wp.mat44),
):
    """link_T[b, l]: link l's world transform at pose b; R_rows / p_rows: every row's palm-frame frame
    (right-hand tree, before the mirror), kept for the backward pass."""
    b = wp.tid()
    R_rows[b, 0] = wp.identity(n=3, dtype=float)
    p_rows[b, 0] = wp.vec3(0.0)
    for r in range(1, tree.row_body.shape[0]):
        k = tree.row_body[r]
        P = tree.parent_row[r]
        q, Rj, A, bv = joint_motion(pose, b, tree, k)
        Rp = R_rows[b, P]
        R_rows[b, r] = Rp @ A
        p_rows[b, r] = p_rows[b, P] + Rp @ bv
    Rroot = palm_rotation(wp.vec3(pose[b, 3], pose[b, 4], pose[b, 5]), wp.vec3(pose[b, 6], pose[b, 7], pose[b, 8]))
    t = wp.vec3(pose[b, 0], pose[b, 1], pose[b, 2])
    for l in range(tree.link_row.shape[0]):
        R = R_rows[b, tree.link_row[l]]
        p = p_rows[b, tree.link_row[l]]
        if tree.mirror_on != 0:
            R = mirrored(R, tree.mirror)
            p = wp.cw_mul(p, tree.mirror)
        Rw = Rroot @ R
        pw = Rroot @ p + t
        # fmt: off
        link_T[b, l] = wp.mat44(
            Rw[0, 0], Rw[0, 1], Rw[0, 2], pw[0],
            Rw[1, 0], Rw[1, 1], Rw[1, 2], pw[1],
            Rw[2, 0], Rw[2, 1], Rw[2, 2], pw[2],
            0.0, 0.0, 0.0, 1.0,
        )
        # fmt: on


@wp.kernel
def link_transforms_backward_kernel(
    pose: wp.array2d(dtype=float),
    tree: HandTree,
    R_rows: wp.array2d(dtype=wp.mat33),
    p_rows: wp.array2d(dtype=wp.vec3),
    grad_T: wp.array2d(dtype=wp.mat44),
    dR_rows: wp.array2d(dtype=wp.mat33),
    dp_rows: wp.array2d(dtype=wp.vec3),
    grad_pose: wp.array2d(dtype=float),
):
    """grad_pose[b] = d sum(grad_T * link_T) / d pose[b] (the bottom rows of grad_T ignored); dR_rows / dp_rows
    (zeros on entry) are each pose's scratch for the rows' gradients."""
    b = wp.tid()
    a1 = wp.vec3(pose[b, 3], pose[b, 4], pose[b, 5])
    a2 = wp.vec3(pose[b, 6], pose[b, 7], pose[b, 8])
    Rroot = palm_rotation(a1, a2)
    dRroot = wp.mat33(0.0)
    dt = wp.vec3(0.0)
    for l in range(tree.link_row.shape[0]):
        r = tree.link_row[l]
        G = grad_T[b, l]
        dRw = wp.mat33(G[0, 0], G[0, 1], G[0, 2], G[1, 0], G[1, 1], G[1, 2], G[2, 0], G[2, 1], G[2, 2])
        dpw = wp.vec3(G[0, 3], G[1, 3], G[2, 3])
        R = R_rows[b, r]
        p = p_rows[b, r]
        if tree.mirror_on != 0:
            R = mirrored(R, tree.mirror)
            p = wp.cw_mul(p, tree.mirror)
        dRroot = dRroot + dRw @ wp.transpose(R) + wp.outer(dpw, p)
        dt = dt + dpw
        dR = wp.transpose(Rroot) @ dRw
        dp = wp.transpose(Rroot) @ dpw
        if tree.mirror_on != 0:
            dR = mirrored(dR, tree.mirror)
            dp = wp.cw_mul(dp, tree.mirror)
        dR_rows[b, r] = dR_rows[b, r] + dR
        dp_rows[b, r] = dp_rows[b, r] + dp
    for i in range(tree.row_body.shape[0] - 1):
        r = tree.row_body.shape[0] - 1 - i
        k = tree.row_body[r]
        P = tree.parent_row[r]
        j = tree.jidx[k]
        q, Rj, A, bv = joint_motion(pose, b, tree, k)
        Rp = R_rows[b, P]
        dRr = dR_rows[b, r]
        dpr = dp_rows[b, r]
        dR_rows[b, P] = dR_rows[b, P] + dRr @ wp.transpose(A) + wp.outer(dpr, bv)
        dp_rows[b, P] = dp_rows[b, P] + dpr
        dA = wp.transpose(Rp) @ dRr
        dbv = wp.transpose(Rp) @ dpr
        dRj = wp.transpose(tree.rot0[k]) @ dA - wp.outer(wp.transpose(tree.rot0[k]) @ dbv, tree.jpos[k])
        dq = float(0.0)
        if tree.slide[k] != 0:
            dq += wp.dot(tree.rot0[k] @ tree.axis[k], dbv)
        if tree.hinge[k] != 0:
            dRj_dq = wp.cos(q) * tree.K[k] + wp.sin(q) * tree.K2[k]
            for u in range(3):
                for v in range(3):
                    dq += dRj[u, v] * dRj_dq[u, v]
        if j >= 0:
            grad_pose[b, 9 + j] = grad_pose[b, 9 + j] + dq
    # the palm's 6D rotation: back through b3 = b1 x b2, b2 = a2p / |a2p|, a2p = a2 - (b1 . a2) b1, b1 = a1 / |a1|
    n1 = wp.length(a1)
    b1 = a1 / n1
    s = wp.dot(b1, a2)
    a2p = a2 - s * b1
    n2 = wp.length(a2p)
    b2 = a2p / n2
    g1 = wp.vec3(dRroot[0, 0], dRroot[1, 0], dRroot[2, 0])
    g2 = wp.vec3(dRroot[0, 1], dRroot[1, 1], dRroot[2, 1])
    g3 = wp.vec3(dRroot[0, 2], dRroot[1, 2], dRroot[2, 2])
    g1 = g1 + wp.cross(b2, g3)
    g2 = g2 + wp.cross(g3, b1)
    ga2p = (g2 - b2 * wp.dot(b2, g2)) / n2
    gs = -wp.dot(ga2p, b1)
    ga2 = ga2p + gs * b1
    g1 = g1 - s * ga2p + gs * a2
    ga1 = (g1 - b1 * wp.dot(b1, g1)) / n1
    for c in range(3):
        grad_pose[b, c] = dt[c]
        grad_pose[b, 3 + c] = ga1[c]
        grad_pose[b, 6 + c] = ga2[c]


def link_transforms(tree: HandTree, pose, R_rows, p_rows, link_T, stream=None):
    """Link transforms (B, L) of poses (B, 31) of the hand ``tree``."""
    wp.launch(link_transforms_kernel, dim=pose.shape[0], inputs=[pose, tree],
              outputs=[R_rows, p_rows, link_T], device=pose.device, stream=stream)


def link_transforms_backward(tree: HandTree, pose, R_rows, p_rows, grad_T, dR_rows, dp_rows, grad_pose, stream=None):
    """Gradient (B, 31) of sum(grad_T * link_T) w.r.t. the poses; ``dR_rows``, ``dp_rows`` and ``grad_pose`` zeroed."""
    wp.launch(link_transforms_backward_kernel, dim=pose.shape[0],
              inputs=[pose, tree, R_rows, p_rows, grad_T, dR_rows, dp_rows], outputs=[grad_pose],
              device=pose.device, stream=stream)

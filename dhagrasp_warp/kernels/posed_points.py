"""Warp kernels for the world positions of points fixed to the links of a posed hand, and their gradient
with respect to the link transforms. No torch here.

The points come grouped by link: link l owns the local points ``starts[l] .. starts[l + 1] - 1``, each
given in its link's frame. A world point is p = R q + t with (R, t) from ``link_T[b, l]``. The backward
pass gives each (hand, link) one thread that sums its own points' contributions in order, so it needs no
atomics and its result does not depend on the launch (the same bits on every run of a device).
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def posed_points_kernel(
    link_T: wp.array2d(dtype=wp.mat44),
    local: wp.array(dtype=wp.vec3),
    point_link: wp.array(dtype=wp.int32),
    world: wp.array2d(dtype=wp.vec3),
):
    """world[b, n] = R q + t, q = local[n], (R, t) = link_T[b, point_link[n]]."""
    b, n = wp.tid()
    T = link_T[b, point_link[n]]
    q = local[n]
    world[b, n] = wp.vec3(
        T[0, 0] * q[0] + T[0, 1] * q[1] + T[0, 2] * q[2] + T[0, 3],
        T[1, 0] * q[0] + T[1, 1] * q[1] + T[1, 2] * q[2] + T[1, 3],
        T[2, 0] * q[0] + T[2, 1] * q[1] + T[2, 2] * q[2] + T[2, 3],
    )


@wp.kernel
def posed_points_backward_kernel(
    local: wp.array(dtype=wp.vec3),
    starts: wp.array(dtype=wp.int32),
    grad_world: wp.array2d(dtype=wp.vec3),
    grad_T: wp.array2d(dtype=wp.mat44),
):
    """grad_T[b, l] = sum over link l's points n of g [q, 1]^T in its top three rows (g = grad_world[b, n]),
    the bottom row 0."""
    b, l = wp.tid()
    dR = wp.mat33(0.0)
    dt = wp.vec3(0.0)
    for n in range(starts[l], starts[l + 1]):
        g = grad_world[b, n]
        dR += wp.outer(g, local[n])
        dt += g
    # fmt: off
    grad_T[b, l] = wp.mat44(
        dR[0, 0], dR[0, 1], dR[0, 2], dt[0],
        dR[1, 0], dR[1, 1], dR[1, 2], dt[1],
        dR[2, 0], dR[2, 1], dR[2, 2], dt[2],
        0.0, 0.0, 0.0, 0.0,
    )
    # fmt: on


def posed_points(link_T, local, point_link, world, stream=None):
    """World points (B, N) of the hands posed by link_T (B, L); see ``posed_points_kernel``."""
    wp.launch(posed_points_kernel, dim=world.shape, inputs=[link_T, local, point_link], outputs=[world],
              device=world.device, stream=stream)


def posed_points_backward(local, starts, grad_world, grad_T, stream=None):
    """Gradient of sum(grad_world * world) w.r.t. link_T (B, L), written whole (no zeroing needed)."""
    wp.launch(posed_points_backward_kernel, dim=grad_T.shape, inputs=[local, starts, grad_world],
              outputs=[grad_T], device=grad_T.device, stream=stream)

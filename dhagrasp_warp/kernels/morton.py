"""Spatial ordering of query points along a Morton (Z-order) curve. No torch here.

Query kernels take an ``order`` array and process points[order[tid]]: neighbouring threads then
traverse the same BVH nodes (less divergence on GPU, better caches on both devices). Results do not
depend on the order; only the speed does. Points can be sorted within groups of consecutive points
(e.g. one hand's points, whose link frames are shared) or all together (one object for everyone).
"""

import warp as wp

BITS = 10  # per axis: a 1024^3 grid over the points' bounding box, 30-bit keys


@wp.func
def spread_bits(x: int):
    """Insert two zero bits between each of the 10 low bits of x."""
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    x = (x | (x << 2)) & 0x09249249
    return x


@wp.func
def grid_coordinate(x: float, lower: float, extent: float):
    return int(wp.clamp((x - lower) / wp.max(extent, 1.0e-12), 0.0, 1.0) * float((1 << BITS) - 1))


@wp.kernel
def morton_key_kernel(
    points: wp.array(dtype=wp.vec3),
    bounds: wp.array(dtype=wp.vec3),
    group_size: int,
    keys: wp.array(dtype=wp.int64),
    order: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    p = points[i]
    lower = bounds[0]
    extent = bounds[1] - lower
    x = spread_bits(grid_coordinate(p[0], lower[0], extent[0]))
    y = spread_bits(grid_coordinate(p[1], lower[1], extent[1]))
    z = spread_bits(grid_coordinate(p[2], lower[2], extent[2]))
    keys[i] = (wp.int64(i // group_size) << wp.int64(3 * BITS)) | wp.int64((x << 2) | (y << 1) | z)
    order[i] = i


def spatial_order(points: wp.array, bounds: wp.array, group_size: int, keys: wp.array, order: wp.array,
                  stream=None):
    """order[:n] = indices of the n points sorted by (i // group_size, Morton key over ``bounds``).

    ``bounds`` (2,) vec3 = (lower, upper); ``keys`` (int64) and ``order`` (int32) are scratch arrays
    of length 2 n (the radix sort's working space).
    """
    n = points.shape[0]
    groups = (n + group_size - 1) // group_size
    wp.launch(morton_key_kernel, dim=n, inputs=[points, bounds, group_size], outputs=[keys, order],
              device=points.device, stream=stream)
    with wp.ScopedStream(stream, sync_enter=False):
        wp.utils.radix_sort_pairs(keys, order, n, end_bit=3 * BITS + max(groups - 1, 1).bit_length())

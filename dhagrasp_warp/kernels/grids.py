"""Signed-distance grids that bound a mesh's signed distance s away from its surface, shared by the hand's
links (``hand_sdf``) and the objects (``mesh_sdf``). No torch here.

s is computed once at the nodes of a regular grid over the mesh's box. Away from mesh holes s is
1-Lipschitz, so for the node n nearest a query q: s(n) - |q - n| <= s(q) <= s(n) + |q - n|. A kernel
may then skip a mesh query whose answer the bound already gives (a point surely outside, or surely
farther than a radius); the results are the same as without the grid.
"""

from __future__ import annotations

import numpy as np
import warp as wp

GRID_TOL = 1.0e-5  # metres of slack on the grid bound (float32 rounding)
NO_BOUND = -1.0e6  # grid values below this carry no bound (nodes near a mesh hole)


def grid_nodes(lower, dims, spacing: float) -> np.ndarray:
    """(prod(dims), 3) float32: the nodes lower + spacing * (i, j, k), k fastest."""
    return _nodes(lower, _ijk([0, 0, 0], np.asarray(dims) - 1), spacing)


def _ijk(first, last) -> np.ndarray:
    """(n, 3) int: the node indices (i, j, k) from ``first`` to ``last`` (inclusive), k fastest."""
    return np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(first, last)], indexing="ij"), -1).reshape(-1, 3)


def _nodes(lower, ijk: np.ndarray, spacing: float) -> np.ndarray:
    return (np.asarray(lower, np.float32) + spacing * ijk).astype(np.float32)


def unbound_near_holes(values: np.ndarray, lower, dims, spacing: float, vertices, faces) -> np.ndarray:
    """``values`` (the signed distance at the :func:`grid_nodes` of ``lower``, ``dims``, ``spacing``) with the nodes
    near a hole set to ``2 * NO_BOUND``: the winding-number sign of a mesh with holes flips off the surface on a
    cap spanning each hole, where s jumps; nodes closer to a hole than half its perimeter plus a cell and 1 mm
    carry no bound. Only the nodes in each hole's box grown by that reach (and a node more, for rounding) are
    measured: a hole is small, the grid not."""
    from scipy.spatial import cKDTree

    dims = np.asarray(dims)
    for points, perimeter in holes(vertices, faces):
        reach = 0.5 * perimeter + spacing * np.sqrt(3.0) + 1.0e-3
        first = np.maximum(np.floor((points.min(0) - reach - lower) / spacing) - 1, 0).astype(np.int64)
        last = np.minimum(np.ceil((points.max(0) + reach - lower) / spacing) + 1, dims - 1).astype(np.int64)
        if (last < first).any():
            continue
        ijk = _ijk(first, last)
        close = cKDTree(points).query(_nodes(lower, ijk, spacing), distance_upper_bound=reach)[0] < reach
        values[((ijk[close, 0] * dims[1] + ijk[close, 1]) * dims[2] + ijk[close, 2])] = 2.0 * NO_BOUND
    return values


def holes(vertices, faces, step: float = 5.0e-4) -> list[tuple[np.ndarray, float]]:
    """The mesh's holes (boundary edges, of one face each after merging duplicate vertices, grouped
    into connected loops): per hole, points every ``step`` along it (K, 3) and its perimeter (m)."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=True)
    edges = mesh.edges_sorted[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)]
    out = []
    for loop in trimesh.graph.connected_components(edges, min_len=1):
        seg = mesh.vertices[edges[np.isin(edges[:, 0], loop)]]
        length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
        pts = [a + t[:, None] * (b - a) for (a, b), n in zip(seg, np.ceil(length / step).astype(int) + 1)
               for t in [np.linspace(0.0, 1.0, n)]]
        out.append((np.concatenate(pts), float(length.sum())))
    return out


@wp.func
def nearest_node(grid: wp.array(dtype=float), offset: int, dims: wp.vec3i, spacing: float, lower: wp.vec3,
                 q: wp.vec3):
    """(s(n), |q - n|) for the grid node n nearest to local point q (in the box).

    With s 1-Lipschitz: s(n) - |q - n| <= s(q) <= s(n) + |q - n| (negative inside).
    """
    f = (q - lower) / spacing
    i = wp.clamp(int(wp.floor(f[0] + 0.5)), 0, dims[0] - 1)
    j = wp.clamp(int(wp.floor(f[1] + 0.5)), 0, dims[1] - 1)
    k = wp.clamp(int(wp.floor(f[2] + 0.5)), 0, dims[2] - 1)
    node = lower + spacing * wp.vec3(float(i), float(j), float(k))
    return grid[offset + (i * dims[1] + j) * dims[2] + k], wp.length(q - node)

"""Torch front end of the Warp distance kernels: mesh signed distance (one mesh, or a set of meshes with an
object per batch row), E_pho, E_phh, Chamfer; and of the posed hand points (:class:`LinkPoints`).

Warp arrays alias the torch tensors (``wp.from_torch``) and kernels run on torch's current stream:
no host copies and no device synchronisation, except the optional finite check on inputs
(``check_finite=True``, the default, reads one flag back from the device; pass False in hot loops).
Kernels compute in float32. float64 inputs are cast to float32 on the way in; results come back
in the input's dtype (with float32 precision). Each kernel writes the analytic gradient
(d distance / d point, exact for the closest-point distance) next to the value in the forward
pass; backward only scales it, except HandSDF.depth whose backward kernel also scatters into link_T.
Double backward is not supported.
"""

import numpy as np
import torch
import warp as wp

from dhagrasp_warp.kernels import full_check, hand_sdf, mesh_sdf, morton, posed_points, reduce
from dhagrasp_warp.warp_torch import warp_stream as _stream
from dhagrasp_warp.warp_torch import warp_tensor
from dhagrasp_warp.warp_torch import warp_view as _wp

CHAMFER_CHUNK = 1 << 24  # pairwise distances held at once by chamfer_distance
#: Relative slack on a cull radius (:meth:`MeshSDF.near`): a point is skipped only when surely beyond it.
CULL_SLACK = 1.0e-3
OBJECT_GRID_DIVISIONS = 128  # FullGeometryCheck: the object's distance grid step is its box diagonal / this


def _host_array(x):
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x


def _query(x, name: str, device: torch.device, check_finite: bool, ndim: int | None = None):
    """Validate a (..., 3) float tensor on ``device``; return it float32 and contiguous."""
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"{name}: expected float32 or float64, got {x.dtype}")
    if x.dim() == 0 or x.shape[-1] != 3 or (ndim is not None and x.dim() != ndim):
        want = "(..., 3)" if ndim is None else "(" + ", ".join(["*"] * (ndim - 1) + ["3"]) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(x.shape)}")
    if x.device != device:
        raise ValueError(f"{name}: tensor is on {x.device}, expected {device} (where the meshes live)")
    if check_finite and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: contains NaN or inf")
    return x.to(torch.float32).contiguous()


def _order(points: torch.Tensor, sort: bool, group_size: int | None = None) -> torch.Tensor:
    """(n,) int32 processing order of flat (n, 3) points: the identity, or along a Morton curve
    (within groups of ``group_size`` consecutive points; all together by default)."""
    n = points.shape[0]
    if not sort or n == 0:
        return torch.arange(n, dtype=torch.int32, device=points.device)
    keys = torch.empty(2 * n, dtype=torch.int64, device=points.device)
    order = torch.empty(2 * n, dtype=torch.int32, device=points.device)
    bounds = torch.stack((points.amin(dim=0), points.amax(dim=0)))
    morton.spatial_order(_wp(points, wp.vec3), _wp(bounds, wp.vec3), group_size or n, _wp(keys), _wp(order),
                         stream=_stream(points.device))
    return order[:n]


class _RowSum(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        out = torch.empty(x.shape[0], dtype=torch.float32, device=x.device)
        if x.shape[0]:
            reduce.row_sum(_wp(x), _wp(out), stream=_stream(x.device))
        ctx.shape = x.shape
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        return grad[:, None].expand(ctx.shape)


def row_sum(x: torch.Tensor) -> torch.Tensor:
    """(B, N) -> (B,) sum over the last dimension, differentiable, each row's sum the same bits in any batch:
    on a CUDA device one thread a row adds it in order (``kernels.reduce``; torch's CUDA sums split a row by
    the tensor's shape, so a pair's energy would depend on how many pairs share its batch); elsewhere
    ``x.sum(-1)`` (torch's CPU sum of a row does not depend on the other rows)."""
    if x.device.type != "cuda" or x.dim() != 2:
        return x.sum(-1)
    return _RowSum.apply(x.to(torch.float32).contiguous()).to(x.dtype)


class _KernelGradient(torch.autograd.Function):
    """value = run(points); the kernel wrote d value / d points alongside, backward scales it."""

    @staticmethod
    def forward(ctx, points, run):
        value, grad = run(points)
        ctx.save_for_backward(grad)
        return value

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_value):
        (grad,) = ctx.saved_tensors
        return grad_value.reshape(grad_value.shape + (1,) * (grad.dim() - grad_value.dim())) * grad, None


def _distance(points, device, check_finite: bool, sort: bool, launch, ndim: int | None = None,
              group_size: int | None = None):
    """Distances (...,) of points (..., 3) from ``launch(points, order, dist, grad, stream)`` (Warp arrays),
    differentiable w.r.t. the points through the gradient the kernel writes; ``sort``: in Morton order (within
    groups of ``group_size`` consecutive points, see :func:`_order`)."""
    x = _query(points, "points", device, check_finite, ndim)
    flat = x.reshape(-1, 3)

    def run(p):
        dist = torch.empty(p.shape[0], dtype=torch.float32, device=device)
        grad = torch.empty_like(p)
        order = _order(p, sort, group_size)
        launch(_wp(p, dtype=wp.vec3), _wp(order), _wp(dist), _wp(grad, dtype=wp.vec3), _stream(device))
        return dist, grad

    return _KernelGradient.apply(flat, run).reshape(x.shape[:-1]).to(points.dtype)


def _radius(radius, points: torch.Tensor, device) -> tuple[torch.Tensor, int]:
    """(B,) float32 radii, one a batch row of ``points`` (B, ..., 3) (a number: the same for every row), and
    the points a row."""
    rows = points.shape[0] if points.dim() > 1 else 1
    r = torch.as_tensor(radius, dtype=torch.float32, device=device).reshape(-1)
    if r.numel() == 1:
        r = r.expand(rows)
    if r.shape != (rows,):
        raise ValueError(f"radius: expected a number or shape ({rows},), got {tuple(r.shape)}")
    return r.contiguous(), int(np.prod(points.shape[1:-1], dtype=np.int64)) if points.dim() > 1 else 1


class MeshSDF:
    """Signed distance to a triangle mesh (negative inside, winding-number sign), built once.

    ``vertices`` (V, 3) and ``faces`` (F, 3) are numpy arrays or tensors; the mesh lives on ``device``
    and every query must be on that device. ``sort_points`` processes distance queries along a
    Morton curve (same results, more coherent BVH traversal; None, the default: on a CUDA device only; on
    the CPU the sort cost more than it saved, SymOpt's step 80 -> 71 ms without it). ``cull``: :meth:`depth` and :meth:`near` skip
    the mesh query of points outside the mesh's box (same results; False queries every point, a baseline);
    with ``grid_nodes`` > 1 (a signed-distance grid of that many nodes along the box's longest side, built
    once, ``kernels/grids.py``) also of the points the grid proves outside, or beyond the radius.
    """

    def __init__(self, vertices, faces, device="cpu", check_finite: bool = True, sort_points: bool | None = None,
                 name: str = "mesh", cull: bool = True, grid_nodes: int = 0):
        self.wp_device = wp.get_device(str(device))
        self.device = torch.device(wp.device_to_torch(self.wp_device))
        self.check_finite = check_finite
        self.sort_points = self.wp_device.is_cuda if sort_points is None else sort_points
        self.cull = cull   # box tests before the mesh queries of depth() and near(); False: every point queried
        self.tri = mesh_sdf.build_mesh(_host_array(vertices), _host_array(faces), self.wp_device, name, grid_nodes)

    def _distance(self, points, kernel):
        return _distance(points, self.device, self.check_finite, self.sort_points,
                         lambda p, order, dist, grad, stream: kernel(self.tri, p, order, dist, grad, stream=stream))

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) -> (...,) signed distance, differentiable w.r.t. points."""
        return self._distance(points, mesh_sdf.signed_distance)

    def unsigned(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) -> (...,) unsigned distance to the surface, differentiable w.r.t. points."""
        return self._distance(points, mesh_sdf.unsigned_distance)

    def depth(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) -> (...,) depth inside the mesh, ``(-self(points)).clamp_min(0)`` bit for bit (and its
        gradient), with no BVH query for points that the mesh's bounding box (or grid) proves outside;
        differentiable."""
        if not self.cull:
            return (-self(points)).clamp_min(0)
        return self._distance(points, mesh_sdf.depth)

    def near(self, points: torch.Tensor, radius) -> torch.Tensor:
        """(B, ..., 3) -> (B, ...): the signed distance (as ``self(points)``, bit for bit) of the points within
        ``radius`` (a number, or (B,) one a row) of the mesh; the points that the mesh's bounding box (or grid)
        proves farther get 1e6 m and a zero gradient with no BVH query (for capped terms), the others between
        may get either."""
        r, row_len = _radius(radius, points, self.device)
        if not self.cull:
            return self(points)
        return self._distance(points, lambda tri, p, order, dist, grad, stream: mesh_sdf.near_signed_distance(
            tri, p, order, _wp(r), row_len, dist, grad, stream=stream))

    def boxes(self, rows: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The mesh's axis-aligned box, the box tests' own (lower, upper), for ``rows`` batch rows: (rows, 3) each."""
        return tuple(warp_tensor(a).expand(rows, 3) for a in (self.tri.lowers, self.tri.uppers))

    def closest(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., 3) -> closest surface points (..., 3) and their faces' unit normals (..., 3); no grad."""
        x = _query(points, "points", self.device, self.check_finite).reshape(-1, 3)
        closest, normal = torch.empty_like(x), torch.empty_like(x)
        mesh_sdf.closest_point(self.tri, _wp(x, dtype=wp.vec3), _wp(closest, dtype=wp.vec3),
                               _wp(normal, dtype=wp.vec3), stream=_stream(self.device))
        return closest.reshape(points.shape).to(points.dtype), normal.reshape(points.shape).to(points.dtype)

    def ray_hits(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """First surface hits of rays (shapes broadcast, (..., 3)); no grad.

        Returns hit points (..., 3) and distances t (...,) along the normalised directions. A miss,
        or a zero direction, gives t = inf and hit = origin (finite): mask with ``torch.isfinite(t)``.
        """
        o = _query(origins, "origins", self.device, self.check_finite)
        d = _query(directions, "directions", self.device, self.check_finite)
        o, d = (x.contiguous() for x in torch.broadcast_tensors(o, d))
        shape = o.shape
        o, d = o.reshape(-1, 3), d.reshape(-1, 3)
        hit = torch.empty_like(o)
        t = torch.empty(o.shape[0], dtype=torch.float32, device=self.device)
        mesh_sdf.ray_hit(self.tri, _wp(o, dtype=wp.vec3), _wp(d, dtype=wp.vec3),
                         _wp(hit, dtype=wp.vec3), _wp(t), stream=_stream(self.device))
        return hit.reshape(shape).to(origins.dtype), t.reshape(shape[:-1]).to(origins.dtype)


class MeshSDFSet:
    """Signed distance to one of several meshes per batch row: row b of the points is measured against
    ``sdfs[object_index[b]]``, all rows in one launch (pairs on different objects in one batch).

    ``sdfs``: the objects' :class:`MeshSDF` (one device; their meshes are shared, not rebuilt). A point's
    distance is exactly (bit for bit) what its own object's :class:`MeshSDF` gives. ``sort_points`` processes
    each row's points along a Morton curve (rows of different objects are not mixed; pass rows grouped by
    object for the most coherent BVH traversal; None: as the meshes', by default on a CUDA device only).
    """

    def __init__(self, sdfs: list[MeshSDF], check_finite: bool = True, sort_points: bool | None = None):
        self.sdfs = list(sdfs)
        if not self.sdfs:
            raise ValueError("MeshSDFSet: needs at least one MeshSDF")
        self.device, self.wp_device = self.sdfs[0].device, self.sdfs[0].wp_device
        if any(s.device != self.device for s in self.sdfs):
            raise ValueError("MeshSDFSet: all meshes must live on one device")
        self.check_finite = check_finite
        self.sort_points = self.sdfs[0].sort_points if sort_points is None else sort_points
        self.cull = all(s.cull for s in self.sdfs)   # as MeshSDF's
        self.meshes = mesh_sdf.mesh_set([s.tri for s in self.sdfs])

    def __len__(self) -> int:
        return len(self.sdfs)

    def _rows(self, points: torch.Tensor, object_index: torch.Tensor) -> torch.Tensor:
        if not isinstance(object_index, torch.Tensor) or object_index.dtype.is_floating_point:
            raise ValueError("object_index: expected an integer torch.Tensor")
        if object_index.shape != points.shape[:1] or object_index.device != self.device:
            raise ValueError(f"object_index: expected shape ({points.shape[0]},) on {self.device}, got "
                             f"{tuple(object_index.shape)} on {object_index.device}")
        if self.check_finite and len(object_index) and not bool(
                ((object_index >= 0) & (object_index < len(self))).all()):
            raise ValueError(f"object_index: values must lie in [0, {len(self)})")
        return object_index.to(torch.int32).contiguous()

    def _distance(self, points, object_index, kernel):
        rows = self._rows(points, object_index)
        per_row = int(np.prod(points.shape[1:-1], dtype=np.int64))
        return _distance(points, self.device, self.check_finite, self.sort_points,
                         lambda p, order, dist, grad, stream: kernel(self.meshes, p, order, dist, grad, stream=stream,
                                                                     rows=_wp(rows), per_row=per_row),
                         group_size=max(per_row, 1))

    def __call__(self, points: torch.Tensor, object_index: torch.Tensor) -> torch.Tensor:
        """(B, ..., 3) points, (B,) object of each row -> (B, ...) signed distance, differentiable w.r.t. points."""
        return self._distance(points, object_index, mesh_sdf.signed_distance)

    def unsigned(self, points: torch.Tensor, object_index: torch.Tensor) -> torch.Tensor:
        """(B, ..., 3), (B,) -> (B, ...) unsigned distance to each row's object, differentiable w.r.t. points."""
        return self._distance(points, object_index, mesh_sdf.unsigned_distance)

    def depth(self, points: torch.Tensor, object_index: torch.Tensor) -> torch.Tensor:
        """(B, ..., 3), (B,) -> (B, ...) depth inside each row's object (:meth:`MeshSDF.depth`), differentiable."""
        if not self.cull:
            return (-self(points, object_index)).clamp_min(0)
        return self._distance(points, object_index, mesh_sdf.depth)

    def near(self, points: torch.Tensor, object_index: torch.Tensor, radius) -> torch.Tensor:
        """(B, ..., 3), (B,), radius (a number or (B,)) -> (B, ...): :meth:`MeshSDF.near` on each row's object."""
        r, row_len = _radius(radius, points, self.device)
        if not self.cull:
            return self(points, object_index)
        return self._distance(points, object_index, lambda meshes, p, order, dist, grad, stream, rows, per_row:
                              mesh_sdf.near_signed_distance(meshes, p, order, _wp(r), row_len, dist, grad,
                                                            stream=stream, rows=rows, per_row=per_row))

    def boxes(self, object_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each row's mesh's axis-aligned box, the box tests' own (lower, upper): (B, 3) each."""
        return tuple(warp_tensor(a)[object_index] for a in (self.meshes.lowers, self.meshes.uppers))

    def closest(self, points: torch.Tensor, object_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, ..., 3), (B,) -> closest points on each row's object and their faces' unit normals; no grad."""
        rows = self._rows(points, object_index)
        per_row = max(int(np.prod(points.shape[1:-1], dtype=np.int64)), 1)
        x = _query(points, "points", self.device, self.check_finite).reshape(-1, 3)
        closest, normal = torch.empty_like(x), torch.empty_like(x)
        mesh_sdf.closest_point(self.meshes, _wp(x, dtype=wp.vec3), _wp(closest, dtype=wp.vec3),
                               _wp(normal, dtype=wp.vec3), stream=_stream(self.device), rows=_wp(rows),
                               per_row=per_row)
        return closest.reshape(points.shape).to(points.dtype), normal.reshape(points.shape).to(points.dtype)

    def bound(self, object_index: torch.Tensor) -> "RowSDF":
        """This set with each batch row's object fixed: a :class:`RowSDF` for rows ``object_index`` (B,)."""
        return RowSDF(self, object_index)


class RowSDF:
    """A :class:`MeshSDFSet` bound to the objects of a batch's rows (``object_index`` (B,)): called like a
    :class:`MeshSDF` on (B, ..., 3) points (row b measured against object ``object_index[b]``);
    ``rows[a:b]`` is the view of rows a..b-1 (a chunk of the batch)."""

    def __init__(self, sdfs: MeshSDFSet, object_index: torch.Tensor):
        self.sdfs, self.object_index = sdfs, object_index
        self.device = sdfs.device

    def __len__(self) -> int:
        return len(self.object_index)

    def __getitem__(self, rows: slice) -> "RowSDF":
        return RowSDF(self.sdfs, self.object_index[rows])

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        return self.sdfs(points, self.object_index)

    def unsigned(self, points: torch.Tensor) -> torch.Tensor:
        return self.sdfs.unsigned(points, self.object_index)

    def depth(self, points: torch.Tensor) -> torch.Tensor:
        return self.sdfs.depth(points, self.object_index)

    def near(self, points: torch.Tensor, radius) -> torch.Tensor:
        return self.sdfs.near(points, self.object_index, radius)

    def closest(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.sdfs.closest(points, self.object_index)


def e_pho(sdf: MeshSDF, points: torch.Tensor) -> torch.Tensor:
    """E_pho (DHAGrasp Eq. 2): (B, N, 3) -> (B,) sum over points inside the object of their depth.

    Pass both hands' points (concatenated along N) for the paper's sum over V_r and V_l.
    One fused launch; points outside the object's bounding box are culled. Differentiable.
    """
    x = _query(points, "points", sdf.device, sdf.check_finite, ndim=3)

    def run(p):
        energy = torch.zeros(p.shape[0], dtype=torch.float32, device=sdf.device)
        grad = torch.empty_like(p)
        order = _order(p.reshape(-1, 3), sdf.sort_points)
        mesh_sdf.penetration_energy(sdf.tri, _wp(p, dtype=wp.vec3), _wp(order), _wp(energy),
                                    _wp(grad, dtype=wp.vec3), stream=_stream(sdf.device))
        return energy, grad

    return _KernelGradient.apply(x, run).to(points.dtype)


class _HandDepth(torch.autograd.Function):
    @staticmethod
    def forward(ctx, points, link_T, hsdf):
        B, N = points.shape[:2]
        depth = torch.empty(B, N, dtype=torch.float32, device=points.device)
        link = torch.empty(B, N, dtype=torch.int32, device=points.device)
        grad_local = torch.empty_like(points)
        box = torch.empty(2, B, 3, dtype=torch.float32, device=points.device)   # the hands' world boxes (scratch)
        order = _order(points.reshape(-1, 3), hsdf.sort_points, group_size=N)  # per hand: shared link frames
        hand_sdf.hand_depth(hsdf.links, _wp(points, dtype=wp.vec3), _wp(order), _wp(link_T, dtype=wp.mat44),
                            _wp(depth), _wp(link), _wp(grad_local, dtype=wp.vec3),
                            cull=hsdf.cull, stream=_stream(points.device),
                            hand_lower=_wp(box[0], dtype=wp.vec3), hand_upper=_wp(box[1], dtype=wp.vec3))
        ctx.hsdf = hsdf
        ctx.save_for_backward(points, link_T, link, grad_local)
        return depth

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_depth):
        points, link_T, link, grad_local = ctx.saved_tensors
        grad_points = torch.empty_like(points)
        grad_T = torch.zeros_like(link_T)
        hand_sdf.hand_depth_backward(
            ctx.hsdf.links, _wp(points, dtype=wp.vec3), _wp(link_T, dtype=wp.mat44),
            _wp(link), _wp(grad_local, dtype=wp.vec3), _wp(grad_depth.contiguous()),
            _wp(grad_points, dtype=wp.vec3), _wp(grad_T, dtype=wp.mat44),
            stream=_stream(points.device))
        return grad_points, grad_T, None


class _PosedPoints(torch.autograd.Function):
    @staticmethod
    def forward(ctx, link_T, pts):
        world = torch.empty(link_T.shape[0], pts.count, 3, dtype=torch.float32, device=link_T.device)
        posed_points.posed_points(_wp(link_T, dtype=wp.mat44), pts.local, pts.link, _wp(world, dtype=wp.vec3),
                                  stream=_stream(link_T.device))
        ctx.pts = pts
        return world

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_world):
        pts = ctx.pts
        grad_T = torch.empty(grad_world.shape[0], pts.num_links, 4, 4, dtype=torch.float32, device=grad_world.device)
        posed_points.posed_points_backward(pts.local, pts.starts, _wp(grad_world.contiguous(), dtype=wp.vec3),
                                           _wp(grad_T, dtype=wp.mat44), stream=_stream(grad_world.device))
        return grad_T, None


class LinkPoints:
    """Points fixed to the links of a hand, in the links' frames and grouped by link (``point_link``
    non-decreasing, as ``ShadowHand.point_link``), on the device: :meth:`__call__` maps link transforms to
    world points in one Warp launch, and its gradient w.r.t. the transforms in one more."""

    def __init__(self, local_points, point_link, num_links: int, device="cpu"):
        self.wp_device = wp.get_device(str(device))
        self.device = torch.device(wp.device_to_torch(self.wp_device))
        local = np.asarray(_host_array(local_points), dtype=np.float32)
        link = np.asarray(_host_array(point_link), dtype=np.int64)
        if local.ndim != 2 or local.shape[1] != 3 or link.shape != (len(local),):
            raise ValueError(f"LinkPoints: expected points (N, 3) and their links (N,), got {local.shape} and "
                             f"{link.shape}")
        if len(link) and (np.any(np.diff(link) < 0) or link[0] < 0 or link[-1] >= num_links):
            raise ValueError(f"LinkPoints: point_link must be non-decreasing link indices in [0, {num_links})")
        self.count, self.num_links = len(local), int(num_links)
        self.local = wp.array(local, dtype=wp.vec3, device=self.wp_device)
        self.link = wp.array(link.astype(np.int32), dtype=wp.int32, device=self.wp_device)
        starts = np.searchsorted(link, np.arange(num_links + 1)).astype(np.int32)
        self.starts = wp.array(starts, dtype=wp.int32, device=self.wp_device)

    def __call__(self, link_T: torch.Tensor) -> torch.Tensor:
        """link_T (B, L, 4, 4) -> world points (B, N, 3): R q + t of each point's link; differentiable w.r.t.
        link_T, in its dtype (float32 precision; no finite check: transforms come from checked poses)."""
        batch = link_T.shape[0] if isinstance(link_T, torch.Tensor) and link_T.dim() == 4 else -1
        T = _check_transforms(link_T, batch, self.num_links, self.device, False)
        return _PosedPoints.apply(T, self).to(link_T.dtype)


class HandSDF:
    """Inside-depth of points in an articulated hand: one winding-number mesh per link, in the link's frame.

    ``link_meshes``: list of L ``(vertices (n, 3), faces (m, 3))`` in each link's own frame, e.g.
    ``ShadowHand.link_meshes``. ``cull=False`` disables the per-link box culling and the distance
    grids (same result, slower); ``grid_spacing`` is the step of the per-link distance grids that
    skip needless queries (None: none; see ``kernels.hand_sdf``); ``sort_points=True`` processes each
    hand's points along a Morton curve (same result; off by default: ShadowHand's points come grouped
    by link, which was faster on CPU).
    """

    def __init__(self, link_meshes, device="cpu", check_finite: bool = True, cull: bool = True,
                 sort_points: bool = False, grid_spacing: float | None = hand_sdf.GRID_SPACING):
        self.wp_device = wp.get_device(str(device))
        self.device = torch.device(wp.device_to_torch(self.wp_device))
        self.check_finite = check_finite
        self.cull = cull
        self.sort_points = sort_points
        meshes = [(_host_array(v), _host_array(f)) for v, f in link_meshes]
        self.links = hand_sdf.build_link_meshes(meshes, self.wp_device, grid_spacing=grid_spacing)
        self.num_links = len(meshes)

    def depth(self, points: torch.Tensor, link_T: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3) world, link_T (B, L, 4, 4) world transforms of this hand's links -> (B, N).

        Depth >= 0 inside the hand (max over containing links of the distance to that link's
        surface), 0 outside; differentiable w.r.t. points and link_T (rigid transforms expected;
        the world-to-link map uses R^T, see ``kernels.hand_sdf``).
        """
        x = _query(points, "points", self.device, self.check_finite, ndim=3)
        T = _check_transforms(link_T, x.shape[0], self.num_links, self.device, self.check_finite)
        return _HandDepth.apply(x, T, self).to(points.dtype)


def _check_transforms(link_T, batch: int, num_links: int, device, check_finite: bool):
    if not isinstance(link_T, torch.Tensor):
        raise ValueError(f"link_T: expected a torch.Tensor, got {type(link_T).__name__}")
    if link_T.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"link_T: expected float32 or float64, got {link_T.dtype}")
    if tuple(link_T.shape) != (batch, num_links, 4, 4):
        raise ValueError(f"link_T: expected shape ({batch}, {num_links}, 4, 4) to match points and the "
                         f"hand's {num_links} links, got {tuple(link_T.shape)}")
    if link_T.device != device:
        raise ValueError(f"link_T: tensor is on {link_T.device}, expected {device} (where the meshes live)")
    if check_finite and not bool(torch.isfinite(link_T).all()):
        raise ValueError("link_T: contains NaN or inf")
    return link_T.to(torch.float32).contiguous()


def e_phh(hsdf: HandSDF, points: torch.Tensor, link_T: torch.Tensor) -> torch.Tensor:
    """E_phh (DHAGrasp Eq. 1): (B,) sum over left-hand points (B, N, 3) inside the right hand of their depth.

    ``hsdf`` and ``link_T`` (B, L, 4, 4) describe the right hand; differentiable w.r.t. both inputs.
    """
    return row_sum(hsdf.depth(points, link_T))


def chamfer_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric Chamfer distance (B, Na, 3), (B, Nb, 3) -> (B,), plain torch (any device, differentiable).

    0.5 * (mean_i min_j |a_i - b_j| + mean_j min_i |a_i - b_j|), unsquared, in the points' units.
    Exact differences (no matmul expansion), in chunks of ``CHAMFER_CHUNK`` pairs.
    """
    for name, x in (("a", a), ("b", b)):
        if not isinstance(x, torch.Tensor) or not x.is_floating_point():
            raise ValueError(f"{name}: expected a floating-point torch.Tensor")
        if x.dim() != 3 or x.shape[-1] != 3 or x.shape[1] == 0:
            raise ValueError(f"{name}: expected shape (B, N, 3) with N > 0, got {tuple(x.shape)}")
    if a.shape[0] != b.shape[0] or a.device != b.device:
        raise ValueError(f"a, b: batch sizes and devices must match, got {tuple(a.shape)} on {a.device} "
                         f"and {tuple(b.shape)} on {b.device}")
    return 0.5 * (_nearest(a, b).mean(dim=1) + _nearest(b, a).mean(dim=1))


def _nearest(a, b):
    """(B, Na) distance from each point of a to its nearest point of b."""
    rows = max(1, CHAMFER_CHUNK // max(1, a.shape[0] * b.shape[1]))
    return torch.cat([
        torch.cdist(chunk, b, compute_mode="donot_use_mm_for_euclid_dist").amin(dim=2)
        for chunk in a.split(rows, dim=1)
    ], dim=1)


class FullGeometryCheck:
    """The acceptance test on the whole geometry of dual-hand pairs around one object (Warp kernels
    of ``kernels.full_check``), no gradients.

    ``right``/``left``: the hands' :class:`HandSDF`; ``right_points``/``left_points``: each hand's dense
    surface points ``(local (N, 3), link (N,))`` in its links' frames (e.g.
    ``ShadowHand.dense_surface_points``); ``object_vertices``/``object_faces``: the unit-scale object
    (with a distance grid of step ``object_grid``, default its box diagonal / :data:`OBJECT_GRID_DIVISIONS`, that
    skips points surely outside; the step changes only how many points are queried, never a depth);
    ``object_points`` (M, 3): dense points of the unit-scale object (vertices and edge samples). One call
    returns, per pair, the deepest hand point in the object (``depth_ho_full``), the deepest point of either hand in
    the other (``depth_hh_full``) and the deepest object point in either hand (``depth_oh_full``).
    ``prune=False`` queries every point that the grids do not prove outside, also those that cannot be
    deeper than the pair's deepest found so far (the same depths, more queries; a benchmark's baseline).
    ``stop_above`` (m; with ``prune``): a depth that has passed it stops its pair's queries, so each depth is exact
    where it is at most ``stop_above`` and otherwise a lower bound above it (the test ``depth <= stop_above``
    the same as with exact depths, for fewer queries of the pairs that fail it).
    """

    def __init__(self, right: HandSDF, left: HandSDF, right_points, left_points, object_vertices, object_faces,
                 object_points, object_grid: float | None = None, prune: bool = True,
                 stop_above: float | None = None):
        self.right, self.left, self.prune, self.stop_above = right, left, prune, stop_above
        self.device, dev = right.device, right.wp_device
        v = _host_array(object_vertices)
        spacing = object_grid or float(np.linalg.norm(v.max(0) - v.min(0))) / OBJECT_GRID_DIVISIONS
        self.object = hand_sdf.build_link_meshes([(v, _host_array(object_faces))], dev, "object", grid_spacing=spacing)
        self._hand_points = [(wp.array(_host_array(p).astype("float32"), dtype=wp.vec3, device=dev),
                              wp.array(_host_array(k).astype("int32"), dtype=wp.int32, device=dev))
                             for p, k in (right_points, left_points)]
        self._object_points = wp.array(_host_array(object_points).astype("float32"), dtype=wp.vec3, device=dev)
        self.n_hand_points = tuple(int(p.shape[0]) for p, _ in self._hand_points)
        self.n_object_points = int(self._object_points.shape[0])

    def __call__(self, right_T: torch.Tensor, left_T: torch.Tensor, scale: torch.Tensor) -> dict:
        """Link transforms (B, L, 4, 4) of both hands and object scales (B,) -> dict of (B,) depths (m)."""
        B = right_T.shape[0]
        Tr = _check_transforms(right_T, B, self.right.num_links, self.device, True)
        Tl = _check_transforms(left_T, B, self.left.num_links, self.device, True)
        s = scale.to(torch.float32).contiguous()
        out = {k: torch.zeros(B, dtype=torch.float32, device=self.device)
               for k in ("depth_ho_full", "depth_hh_full", "depth_oh_full")}
        if B == 0:
            return out
        stream = _stream(self.device)
        wTr, wTl, ws = _wp(Tr, dtype=wp.mat44), _wp(Tl, dtype=wp.mat44), _wp(s)
        hands = ((self.right, wTr, self._hand_points[0], self.left, wTl),
                 (self.left, wTl, self._hand_points[1], self.right, wTr))
        for me, T, (local, link), other, other_T in hands:
            full_check.hand_in_object(self.object, ws, me.links, local, link, T, _wp(out["depth_ho_full"]), stream,
                                      self.prune, self.stop_above)
            full_check.hand_in_hand(other.links, other_T, me.links, local, link, T, _wp(out["depth_hh_full"]), stream,
                                    self.prune, self.stop_above)
            full_check.object_in_hand(me.links, T, self._object_points, ws, _wp(out["depth_oh_full"]), stream,
                                      self.prune, self.stop_above)
        return out

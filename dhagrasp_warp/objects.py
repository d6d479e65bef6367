"""Object meshes: a plain data record, a checked loader, and DexGraspNet's normalisation.

DexGraspNet stores its objects (``data/meshdata/<code>/coacd/decomposed.obj``) unit-normalised:
the bounding-box centre is moved to the origin and the mesh is divided by 1.03 times its largest
vertex radius, so the normalised radius is 1/1.03 (their ``asset_process/normalize.py``). A grasp
then uses the mesh times a per-grasp ``scale``. The stored ``decomposed.obj`` is the CoACD convex
decomposition of that normalised mesh: its bounding-box centre is still at the origin, but its
radius comes out slightly larger (0.978-0.987 on four sample objects) because convex pieces
bulge out. ``ObjectMesh.scale`` follows that convention: the physical object is
``vertices * scale`` (metres).

Part labels travel in a sidecar next to the mesh file, ``<stem>.parts.json``::

    {"format": "dhagrasp-warp-parts", "version": 1, "code": "demo-bottle-000",
     "category": "bottle", "scale": 0.21, "part_names": ["body", "lid"],
     "face_part": [0, 0, ..., 1]}      # one part index per face, in the file's face order

Every key but ``face_part`` and ``part_names`` is optional.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, replace

import numpy as np

from .store.atomic import atomic_write_text

NORMALISED_RADIUS = 1.0 / 1.03
"""Largest vertex radius of a DexGraspNet-normalised mesh."""

PARTS_FORMAT = "dhagrasp-warp-parts"


class MeshError(ValueError):
    """A mesh that cannot be used: the message names the file (or object) and the fault."""


@dataclass
class ObjectMesh:
    """A triangle mesh of one object, optionally segmented into named parts.

    The physical object is ``vertices * scale`` (metres); DexGraspNet and the demo set store
    normalised vertices (radius 1/1.03) with the real size in ``scale``.
    """

    code: str
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    face_part: np.ndarray | None = None  # (F,) int64 index into part_names
    part_names: tuple[str, ...] = ()
    category: str | None = None
    source: str | None = None
    watertight: bool = True
    scale: float = 1.0

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.part_names = tuple(self.part_names)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise MeshError(f"{self.code}: vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise MeshError(f"{self.code}: faces must be (F, 3), got {self.faces.shape}")
        if self.face_part is not None:
            self.face_part = np.asarray(self.face_part, dtype=np.int64)
            _check_face_part(self.face_part, len(self.faces), len(self.part_names), self.code)

    def scaled(self, s: float) -> ObjectMesh:
        """The mesh with vertices multiplied by ``s``; the result's ``scale`` is 1 (its
        vertices are physical). ``obj.scaled(obj.scale)`` is the object in metres."""
        return replace(self, vertices=self.vertices * float(s), scale=1.0)

    def trimesh(self):
        """A ``trimesh.Trimesh`` of the stored vertices (not scaled), order kept."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    def sample_surface(self, n: int, seed: int = 0):
        """Area-weighted surface samples: points (n, 3), face normals (n, 3), face index (n,)."""
        import trimesh

        mesh = self.trimesh()
        points, face_index = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
        return points, mesh.face_normals[face_index], face_index.astype(np.int64)


def _check_face_part(face_part: np.ndarray, n_faces: int, n_parts: int, name: str):
    if face_part.shape != (n_faces,):
        raise MeshError(f"{name}: face_part must have one label per face ({n_faces}), "
                        f"got shape {face_part.shape}")
    if n_faces and (face_part.min() < 0 or face_part.max() >= n_parts):
        raise MeshError(f"{name}: face_part labels must lie in [0, {n_parts}) "
                        f"(part_names has {n_parts} names)")


def _normalisation(vertices: np.ndarray, faces: np.ndarray):
    """Centre (bounding box of the vertices used by faces) and divisor 1.03 * max radius."""
    used = vertices[np.unique(faces)]
    centre = 0.5 * (used.max(axis=0) + used.min(axis=0))
    divisor = 1.03 * np.linalg.norm(used - centre, axis=1).max()
    return centre, divisor


def normalize_mesh(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """DexGraspNet normalisation: bounding-box centre to the origin, then scale so the largest
    vertex radius is 1/1.03. Returns new (V, 3) float64 vertices (faces are unchanged)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    centre, divisor = _normalisation(vertices, np.asarray(faces))
    return (vertices - centre) / divisor


def normalized(obj: ObjectMesh) -> ObjectMesh:
    """``obj`` normalised as DexGraspNet does, its physical size kept in ``scale``."""
    centre, divisor = _normalisation(obj.vertices, obj.faces)
    return replace(obj, vertices=(obj.vertices - centre) / divisor, scale=obj.scale * divisor)


def _merge_duplicate_vertices(vertices: np.ndarray, faces: np.ndarray):
    """Merge exactly coincident vertices (STL stores three per face), keeping first-seen order."""
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(vertices):
        return vertices, faces
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[np.sort(first)], rank[inverse.reshape(-1)][faces]


def check_mesh(vertices: np.ndarray, faces: np.ndarray, name: str) -> bool:
    """Raise MeshError for an empty, non-finite, out-of-range or zero-volume mesh; return
    whether it is watertight (a union of closed parts counts as watertight)."""
    import trimesh
    from scipy.spatial import ConvexHull, QhullError

    if len(faces) == 0 or len(vertices) == 0:
        raise MeshError(f"{name}: empty mesh (no faces)")
    if not np.isfinite(vertices).all():
        raise MeshError(f"{name}: non-finite vertex coordinates (NaN or inf)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(f"{name}: face indices out of range [0, {len(vertices)})")
    used = vertices[np.unique(faces)]
    extent = np.ptp(used, axis=0).max()
    try:
        volume = ConvexHull(used).volume if len(used) >= 4 and extent > 0 else 0.0
    except QhullError:
        volume = 0.0
    if volume <= 1e-9 * extent**3:
        raise MeshError(f"{name}: degenerate mesh with zero volume (all vertices coplanar, "
                        f"collinear or coincident)")
    return bool(trimesh.Trimesh(vertices, faces, process=False).is_watertight)


def _mesh_file(path: str) -> str:
    """The mesh file for ``path``: itself, or a DexGraspNet meshdata folder's decomposed.obj."""
    if os.path.isdir(path):
        inner = os.path.join(path, "coacd", "decomposed.obj")
        if not os.path.isfile(inner):
            raise MeshError(f"{path}: folder without coacd/decomposed.obj "
                            f"(not a DexGraspNet meshdata object)")
        return inner
    if not os.path.isfile(path):
        raise MeshError(f"{path}: no such mesh file")
    return path


def _dexgraspnet_category(code: str) -> str | None:
    """DexGraspNet codes are ``<source>-<category>-<id>`` for ShapeNet sources (core, sem)."""
    fields = code.split("-")
    return fields[1] if len(fields) >= 3 and fields[0] in ("core", "sem") else None


def _read_sidecar(path: str, n_faces: int) -> dict:
    try:
        with open(path) as f:
            meta = json.load(f)
        part_names = tuple(str(name) for name in meta["part_names"])
        face_part = np.asarray(meta["face_part"], dtype=np.int64)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise MeshError(f"{path}: unreadable part sidecar ({e!r})") from e
    if meta.get("format", PARTS_FORMAT) != PARTS_FORMAT:
        raise MeshError(f"{path}: format is {meta['format']!r}, expected {PARTS_FORMAT!r}")
    _check_face_part(face_part, n_faces, len(part_names), path)
    return {"face_part": face_part, "part_names": part_names, "code": meta.get("code"),
            "category": meta.get("category"), "scale": meta.get("scale")}


USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


def read_usd_mesh(path: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Every ``UsdGeom.Mesh`` of a USD stage, in stage order, posed by its world transform and
    concatenated: vertices (V, 3) float64 in stage units, faces (F, 3) (each polygon fanned from its
    first vertex, order kept) and the stage's metersPerUnit. Raises MeshError naming the file."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(path)
    if stage is None:
        raise MeshError(f"{path}: cannot open as a USD stage")
    vertices, faces, offset = [], [], 0
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        points = np.asarray(mesh.GetPointsAttr().Get() or [], dtype=np.float64).reshape(-1, 3)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
        index = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
        if counts.sum() != len(index) or (counts < 3).any() or (index.size and not 0 <= index.min() <= index.max() < len(points)):
            raise MeshError(f"{path}: mesh {prim.GetPath()} has inconsistent faceVertexCounts / faceVertexIndices")
        world = np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()), dtype=np.float64)
        vertices.append(points @ world[:3, :3] + world[3, :3])   # USD's row-vector convention
        first = np.repeat(np.cumsum(counts) - counts, counts - 2)   # fan: (v0, v_k, v_k+1) of each polygon
        k = np.arange(len(first)) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2) + 1
        faces.append(np.stack((index[first], index[first + k], index[first + k + 1]), 1) + offset)
        offset += len(points)
    if not vertices:
        raise MeshError(f"{path}: no UsdGeom.Mesh in the stage")
    return np.concatenate(vertices), np.concatenate(faces), float(UsdGeom.GetStageMetersPerUnit(stage))


def load_object(path, scale: float | None = None) -> ObjectMesh:
    """Load one object mesh from any file trimesh reads (obj, stl, ply, off, glb, ...), a USD stage
    (usd, usda, usdc, usdz: its meshes posed and concatenated, :func:`read_usd_mesh`) or a
    DexGraspNet meshdata folder ``<code>/`` (reads ``<code>/coacd/decomposed.obj``).

    Scenes are concatenated into one mesh; vertex and face order are kept (exactly coincident
    vertices are merged, in first-seen order, only if the mesh as stored is not closed, as in
    STL files). Part labels come from ``<stem>.parts.json`` if present.
    ``scale`` sets ``ObjectMesh.scale`` (default: the sidecar's, else a USD stage's metersPerUnit, else 1). Raises MeshError for a
    missing/unreadable file or an empty, non-finite or zero-volume mesh; warns if the mesh is
    not watertight (it stays usable, ``watertight=False``).
    """
    import trimesh

    path = os.fspath(path)
    mesh_file = _mesh_file(path)
    units = 1.0
    try:
        if mesh_file.lower().endswith(USD_SUFFIXES):
            vertices, faces, units = read_usd_mesh(mesh_file)
        else:
            mesh = trimesh.load(mesh_file, force="mesh", process=False)
            vertices = np.asarray(mesh.vertices, dtype=np.float64)
            faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    except MeshError:
        raise
    except Exception as e:  # trimesh and USD raise many types for bad files
        raise MeshError(f"{mesh_file}: cannot read mesh ({type(e).__name__}: {e})") from e
    watertight = check_mesh(vertices, faces, mesh_file)
    if not watertight:  # STL (and OBJ with split normals) store unshared vertices: merge them
        vertices, faces = _merge_duplicate_vertices(vertices, faces)
        watertight = check_mesh(vertices, faces, mesh_file)
    if not watertight:
        warnings.warn(f"{mesh_file}: mesh is not watertight; inside tests rely on winding "
                      f"numbers and may be unreliable near holes", stacklevel=2)

    is_folder = mesh_file != path
    code = os.path.basename(os.path.normpath(path)) if is_folder else \
        os.path.splitext(os.path.basename(path))[0]
    meta = {"face_part": None, "part_names": (), "code": None, "category": None, "scale": None}
    sidecar = os.path.splitext(mesh_file)[0] + ".parts.json"
    if os.path.isfile(sidecar):
        meta = _read_sidecar(sidecar, len(faces))
    category = meta["category"] or (_dexgraspnet_category(code) if is_folder else None)
    scale = scale if scale is not None else (meta["scale"] if meta["scale"] is not None else units)
    return ObjectMesh(code=meta["code"] or code, vertices=vertices, faces=faces,
                      face_part=meta["face_part"], part_names=meta["part_names"],
                      category=category, source=mesh_file, watertight=watertight,
                      scale=float(scale))


def write_object(obj: ObjectMesh, path) -> str:
    """Write ``obj`` as an OBJ file (float64 exactly, order kept) plus, if it has part labels,
    its ``<stem>.parts.json`` sidecar, each file atomically. Returns the mesh path."""
    path = os.fspath(path)
    lines = [f"# {obj.code}\n"]
    lines += ["v %.17g %.17g %.17g\n" % tuple(v) for v in obj.vertices]  # %.17g round-trips
    lines += ["f %d %d %d\n" % tuple(t) for t in obj.faces + 1]
    atomic_write_text(path, "".join(lines))
    if obj.face_part is not None:
        meta = {"format": PARTS_FORMAT, "version": 1, "code": obj.code,
                "category": obj.category, "scale": obj.scale,
                "part_names": list(obj.part_names), "face_part": obj.face_part.tolist()}
        atomic_write_text(os.path.splitext(path)[0] + ".parts.json", json.dumps(meta))
    return path


SIZE_RANGE = (0.01, 1.0)
"""Bounding-box diagonals (m) of objects the Shadow hands can grasp: 1 cm to 1 m."""


def check_object_size(obj: ObjectMesh, scales=None, any_size: bool = False) -> None:
    """Raise MeshError if ``obj`` scaled by ``scales`` (default ``obj.scale``; any array of
    scales) has a bounding-box diagonal outside SIZE_RANGE, unless ``any_size``."""
    if any_size:
        return
    s = np.atleast_1d(np.asarray(obj.scale if scales is None else scales, dtype=np.float64))
    if s.size == 0:   # no grasps, so no scale to check (the caller says "no grasps")
        return
    diagonal = float(np.linalg.norm(obj.vertices.max(axis=0) - obj.vertices.min(axis=0)))
    low, high = diagonal * s.min(), diagonal * s.max()
    if low < SIZE_RANGE[0] or high > SIZE_RANGE[1]:
        where = obj.source or obj.code
        raise MeshError(f"{where}: bounding-box diagonal {low:.3g}..{high:.3g} m after scaling lies outside "
                        f"{SIZE_RANGE[0]:g}..{SIZE_RANGE[1]:g} m, the hands' size range (--any-size accepts it)")

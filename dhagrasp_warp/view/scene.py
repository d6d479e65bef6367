"""What the viewer draws, read from a dataset folder: no web server here (see :mod:`.app`).

:class:`ViewData` opens a dataset folder (``dhagrasp_warp.dataset``) and, optionally, the folder
``python -m dhagrasp_warp.validate`` wrote (``trials.npz``), and answers per object and grasp:

- :meth:`ViewData.object_parts`: the object's triangles at the grasp's scale, split by part
  (one piece when the mesh has no part labels), each with its colour;
- :meth:`ViewData.hand_meshes`: both hands' link meshes posed by the stored poses (the left hand is
  the project's mirrored left ShadowHand);
- :meth:`ViewData.numbers`: the grasp's stored per-grasp values (depths, energies, Q1, labels, ...)
  and its validation verdicts per friction and gravity direction;
- :meth:`ViewData.contact_points`: object surface samples coloured by each hand's contact map C
  and part map P (DHAGrasp Sec. IV-A, :mod:`dhagrasp_warp.contact`);
- :meth:`ViewData.trajectory`: the SymOpt optimisation of a grasp, from
  ``trajectories/<code>.npz`` (``right_pose``, ``left_pose`` (T, K, 31), ``pairs`` (K,): the grasp
  row of each of the K recorded pairs);
- :meth:`ViewData.motions`: recorded validation trials of a grasp, every ``*.npz`` under the
  validation folder holding ``object_positions`` (T, 3) and ``object_quats`` (T, 4, w x y z), with
  optional ``code``, ``grasp_index``, ``friction``, ``direction``; the object is moved by the
  motion relative to its first frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..dataset import Dataset, DatasetError, read_npz
from ..pose import POSE_DIM
from ..store.layout import trajectory_path

#: Hand colours (RGB 0-255), the same as :mod:`dhagrasp_warp.render`'s.
HAND_RGB = {"right": (224, 138, 60), "left": (208, 80, 143)}
OBJECT_RGB = (140, 140, 140)
PART_RGB = ((76, 114, 176), (85, 168, 104), (129, 114, 178), (100, 181, 205), (147, 120, 96), (140, 140, 140))
#: Hand parts of the part map P: thumb, index, middle, ring, little, palm (contact.HandPart order).
HAND_PART_RGB = ((228, 26, 28), (55, 126, 184), (77, 175, 74), (152, 78, 163), (255, 127, 0), (166, 86, 40))


@dataclass
class Piece:
    """A coloured triangle mesh (physical units, object frame)."""

    name: str
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) uint32
    rgb: tuple[int, int, int]


@dataclass
class Motion:
    """A recorded validation trial: the object's motion."""

    path: Path
    positions: np.ndarray  # (T, 3)
    quats: np.ndarray  # (T, 4) w x y z
    code: str | None = None
    grasp_index: int | None = None
    friction: float | None = None
    direction: str | None = None

    @property
    def title(self) -> str:
        bits = [f"mu={self.friction:g}" if self.friction is not None else "",
                self.direction or "", self.path.name]
        return " ".join(b for b in bits if b)

    def relative(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(rotation (3, 3), translation (3,)) taking the object from frame 0 to frame ``t``."""
        r0, rt = quat_matrix(self.quats[0]), quat_matrix(self.quats[t])
        rot = rt @ r0.T
        return rot, self.positions[t] - rot @ self.positions[0]


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> (3, 3) rotation matrix (float64), by
    :func:`dhagrasp_warp.rotation.quat_to_mat`."""
    from ..rotation import quat_to_mat

    return quat_to_mat(q)


def matrix_quat(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion (w, x, y, z), w >= 0 (float64 numpy, via the project's
    :func:`dhagrasp_warp.rotation.matrix_to_quat`)."""
    import torch

    from ..rotation import matrix_to_quat

    return matrix_to_quat(torch.as_tensor(np.asarray(r, np.float64))).numpy()


class ViewData:
    """A dataset folder (and optional validation folder) opened for viewing; meshes are cached."""

    def __init__(self, folder: str | Path, validation: str | Path | None = None):
        self.dataset = Dataset(folder)
        if not self.dataset.codes:
            raise DatasetError(f"{folder}: the manifest lists no objects")
        self.validation = Path(validation) if validation is not None else None
        self.trials = None
        if self.validation is not None:
            if not self.validation.is_dir():
                raise DatasetError(f"{self.validation}: validation folder is missing")
            self.trials = read_npz(self.validation / "trials.npz", ("codes", "grasp_index", "frictions",
                                                                     "directions", "ours", "anchors"))
        self._objects, self._grasps, self._hands, self._contact = {}, {}, {}, {}
        self._motions = None

    @property
    def codes(self) -> list[str]:
        return self.dataset.codes

    def grasps(self, code: str) -> dict[str, np.ndarray]:
        if code not in self._grasps:
            self._grasps[code] = self.dataset.grasps(code)
        return self._grasps[code]

    def count(self, code: str) -> int:
        return len(self.grasps(code)["right_pose"])

    def object(self, code: str):
        if code not in self._objects:
            self._objects[code] = self.dataset.load_object(code)
        return self._objects[code]

    def scale(self, code: str, index: int) -> float:
        return float(self.grasps(code)["scale"][index])

    def object_parts(self, code: str, index: int) -> list[Piece]:
        """The object at grasp ``index``'s scale: one piece per labelled part, else one piece."""
        obj, s = self.object(code), self.scale(code, index)
        vertices = (obj.vertices * s).astype(np.float32)
        if obj.face_part is None:
            return [Piece(code, vertices, obj.faces.astype(np.uint32), OBJECT_RGB)]
        pieces = []
        for p, name in enumerate(obj.part_names):
            faces = obj.faces[obj.face_part == p]
            if len(faces):
                pieces.append(Piece(name, vertices, faces.astype(np.uint32), PART_RGB[p % len(PART_RGB)]))
        return pieces

    def hand(self, side: str):
        if side not in self._hands:
            from ..hand import ShadowHand

            self._hands[side] = ShadowHand(side, n_surface_points=64)
        return self._hands[side]

    def poses(self, code: str, index: int) -> dict[str, np.ndarray]:
        g = self.grasps(code)
        return {side: g[f"{side}_pose"][index] for side in ("right", "left") if f"{side}_pose" in g}

    def hand_meshes(self, poses: dict[str, np.ndarray]) -> list[Piece]:
        """Link meshes of each hand in ``poses`` ({"right": (31,), "left": (31,)})."""
        import torch

        out = []
        for side, pose in poses.items():
            hand = self.hand(side)
            with torch.no_grad():
                verts, faces = hand.mesh(torch.as_tensor(np.asarray(pose), dtype=hand.dtype)[None])
            out.append(Piece(f"{side} hand", verts[0].numpy().astype(np.float32),
                             faces.numpy().astype(np.uint32), HAND_RGB[side]))
        return out

    def numbers(self, code: str, index: int) -> dict[str, object]:
        """Stored per-grasp values of grasp ``index`` (scalars and short vectors, text labels), and
        validation verdicts ``valid ours mu=...``/``valid anchors mu=...`` as the passing directions."""
        g, n = self.grasps(code), self.count(code)
        out: dict[str, object] = {}
        for key, a in g.items():
            if key in ("right_pose", "left_pose") or len(a) != n or a.ndim > 2 or (a.ndim == 2 and a.shape[1] > 6):
                continue
            v = a[index]
            out[key] = v.item() if np.ndim(v) == 0 else np.asarray(v).tolist()
        if self.trials is not None:
            t = self.trials
            rows = np.flatnonzero((t["codes"] == code) & (t["grasp_index"] == index))
            if len(rows):
                r = rows[0]
                for rule in ("ours", "anchors"):
                    for f, mu in enumerate(t["frictions"]):
                        passed = t[rule][r, f]
                        out[f"valid {rule} mu={mu:g}"] = (
                            "pass" if passed.all() else
                            f"fail ({', '.join(str(d) for d, ok in zip(t['directions'], passed) if not ok)})")
            else:
                out["validation"] = "not validated"
        return out

    def contact_points(self, code: str, index: int, n_points: int = 2048, seed: int = 0):
        """Object surface samples (physical) with, per hand present, contact map C (n,) and part map
        P (n,) (hand part index, 6 = no contact): ``(points, {side: (C, P)})``."""
        key = (code, index, n_points, seed)
        if key not in self._contact:
            import torch

            from ..contact import ContactModel

            obj, s = self.object(code), self.scale(code, index)
            pts, nrm, _ = obj.sample_surface(n_points, seed=seed)
            points = torch.as_tensor(pts * s, dtype=torch.float32)[None]
            normals = torch.as_tensor(nrm, dtype=torch.float32)[None]
            maps = {}
            for side, pose in self.poses(code, index).items():
                model = ContactModel(self.hand(side))
                hc = model(torch.as_tensor(pose, dtype=torch.float32)[None], points, normals)
                maps[side] = (hc.contact[0].numpy(), hc.part[0].numpy())
            self._contact[key] = (points[0].numpy(), maps)
        return self._contact[key]

    def trajectory(self, code: str, index: int) -> dict[str, np.ndarray] | None:
        """{side: (T, 31)} of grasp ``index``'s SymOpt run, or None when none was recorded."""
        path = trajectory_path(self.dataset.folder, code)
        if not path.is_file():
            return None
        z = read_npz(path, ("right_pose", "left_pose", "pair_index"))
        k = np.flatnonzero(np.asarray(z["pair_index"]) == index)
        if not len(k):
            return None
        for side in ("right_pose", "left_pose"):
            if z[side].ndim != 3 or z[side].shape[1:] != (len(z["pair_index"]), POSE_DIM):
                raise DatasetError(f"{path}: {side} must be (T, {len(z['pair_index'])}, {POSE_DIM}), got {z[side].shape}")
        return {"right": z["right_pose"][:, k[0]], "left": z["left_pose"][:, k[0]]}

    def motions(self, code: str, index: int) -> list[Motion]:
        """Recorded validation trials of this grasp (those without a code/grasp_index: of every grasp)."""
        if self._motions is None:
            self._motions = []
            if self.validation is not None:
                for path in sorted(self.validation.rglob("*.npz")):
                    if path.name == "trials.npz":
                        continue
                    z = read_npz(path)
                    if "object_positions" not in z or "object_quats" not in z:
                        continue
                    pos, quat = z["object_positions"], z["object_quats"]
                    if pos.ndim != 2 or pos.shape[1] != 3 or quat.shape != (len(pos), 4) or not len(pos):
                        raise DatasetError(f"{path}: object_positions (T, 3) and object_quats (T, 4) expected, "
                                           f"got {pos.shape} and {quat.shape}")
                    get = lambda k, f: f(z[k]) if k in z else None  # noqa: E731
                    self._motions.append(Motion(path, pos, quat, get("code", str), get("grasp_index", int),
                                                get("friction", float), get("direction", str)))
        return [m for m in self._motions if (m.code in (None, code)) and (m.grasp_index in (None, index))]

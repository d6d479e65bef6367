"""Reading a dataset folder: the manifest, meshes and grasp files, every fault a :class:`DatasetError`
naming the file and the problem (truncated or random files, wrong shapes, NaN poses)."""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..objects import load_object
from .errors import DatasetError
from .layout import FORMAT, POSE_DIM, VERSION, grasps_path, manifest_path, mesh_relpath


def check_poses(poses: np.ndarray, what: str) -> np.ndarray:
    """Validate a (N, 31) real pose array; ``what`` names its origin in the error."""
    poses = np.asarray(poses)
    if poses.ndim != 2 or poses.shape[1] != POSE_DIM:
        raise DatasetError(f"{what}: expected poses of shape (N, {POSE_DIM}), got {poses.shape}")
    if not (np.issubdtype(poses.dtype, np.floating) or np.issubdtype(poses.dtype, np.integer)):
        raise DatasetError(f"{what}: poses must be real numbers, got dtype {poses.dtype}")
    bad = ~np.isfinite(poses).all(axis=1)
    if bad.any():
        raise DatasetError(f"{what}: {int(bad.sum())} pose(s) contain NaN or inf (first at row {int(np.argmax(bad))})")
    return poses


def read_json(path: str | Path, what: str = "json file") -> dict:
    """A JSON object from ``path``; a missing, undecodable or non-object file is a DatasetError."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: {what} is missing")
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, OSError) as e:
        raise DatasetError(f"{path}: unreadable {what} ({type(e).__name__}: {e})") from e
    if not isinstance(value, dict):
        raise DatasetError(f"{path}: {what} must hold a JSON object, got {type(value).__name__}")
    return value


def read_manifest(folder: str | Path) -> dict:
    """The checked manifest of a dataset folder (format, version, object entries with codes)."""
    folder = Path(folder)
    path = manifest_path(folder)
    if not path.is_file():
        raise DatasetError(f"{folder}: not a dataset folder (no manifest.json)")
    manifest = read_json(path, "manifest")
    if manifest.get("format") != FORMAT:
        raise DatasetError(f"{path}: format is {manifest.get('format')!r}, expected {FORMAT!r}")
    if manifest.get("version") != VERSION:
        raise DatasetError(f"{path}: version {manifest.get('version')!r} is not supported (expected {VERSION})")
    objects = manifest.get("objects", [])
    if not isinstance(objects, list):
        raise DatasetError(f"{path}: 'objects' must be a list of entries")
    for i, o in enumerate(objects):
        if not isinstance(o, dict) or not isinstance(o.get("code"), str) or not o["code"]:
            raise DatasetError(f"{path}: object entry {i} has no 'code'")
        if not isinstance(o.get("mesh", ""), str):
            raise DatasetError(f"{path}: object {o['code']!r} has a non-text 'mesh'")
    return manifest


def read_npz(path: str | Path, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """All arrays of an .npz file (no pickles); a missing file, a bad file or a missing key is named."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file is missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("not an .npz archive")
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, AttributeError) as e:
        raise DatasetError(f"{path}: unreadable .npz ({type(e).__name__}: {e})") from e
    except Exception as e:   # numpy raises further types for damaged headers
        raise DatasetError(f"{path}: unreadable .npz ({type(e).__name__}: {e})") from e
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise DatasetError(f"{path}: missing key(s) {missing}")
    return arrays


def load_grasps(path: str | Path, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read one object's grasp file (no pickles), with ``keys`` besides the poses, and validate its
    poses and scales."""
    path = Path(path)
    arrays = read_npz(path, ("right_pose", *keys))
    n = len(check_poses(arrays["right_pose"], f"{path} right_pose"))
    if "left_pose" in arrays and len(check_poses(arrays["left_pose"], f"{path} left_pose")) != n:
        raise DatasetError(f"{path}: left_pose and right_pose have different lengths")
    scale = arrays.get("scale")
    if (scale is None or scale.shape != (n,) or not np.issubdtype(scale.dtype, np.number)
            or np.iscomplexobj(scale) or not (np.isfinite(scale) & (scale > 0)).all()):
        raise DatasetError(f"{path}: 'scale' must be {n} positive finite values")
    return arrays


class Dataset:
    """A dataset folder opened for reading (manifest, meshes, grasps)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.manifest = read_manifest(self.folder)
        self.objects = {o["code"]: o for o in self.manifest.get("objects", [])}

    @property
    def codes(self) -> list[str]:
        return list(self.objects)

    def mesh_path(self, code: str) -> Path:
        entry = self.entry(code)
        path = self.folder / entry.get("mesh", mesh_relpath(code))
        if not path.is_file():
            raise DatasetError(f"{self.folder}: mesh of object {code!r} is missing ({path})")
        return path

    def load_object(self, code: str):
        return load_object(self.mesh_path(code))

    def grasps(self, code: str, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """The arrays of ``grasps/<code>.npz``, poses validated; ``keys`` must be there too."""
        self.entry(code)
        return load_grasps(grasps_path(self.folder, code), keys)

    def entry(self, code: str) -> dict:
        """The manifest entry of ``code``."""
        if code not in self.objects:
            raise DatasetError(f"{self.folder}: no object {code!r} in the manifest")
        return self.objects[code]

    _entry = entry   # the former name

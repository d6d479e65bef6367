"""The dataset folder's layout, named once (format ``dhagrasp-warp-dataset``, version 1)::

    manifest.json          format, version, kind, generator, inputs, config, versions, totals, objects
    objects/<code>.obj     normalised mesh; grasps live in the frame of this mesh times ``scale``
    grasps/<code>.npz      no pickles: ``right_pose`` (N, 31), optional ``left_pose`` (N, 31),
                           ``scale`` (N,), plus per-grasp extras (energies, steps, sources)
    grasps/<code>.json     the object's manifest entry; written last, it marks the object finished

A pose is ``[t(3), rot6d(6), 22 joints in DexGraspNet order]``: the palm frame in the object frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..pose import POSE_DIM

FORMAT = "dhagrasp-warp-dataset"
VERSION = 1
MANIFEST = "manifest.json"


def manifest_path(folder: str | Path) -> Path:
    return Path(folder) / MANIFEST


def mesh_relpath(code: str) -> str:
    """The mesh path of an object as the manifest records it (relative to the folder)."""
    return f"objects/{code}.obj"


def mesh_path(folder: str | Path, code: str) -> Path:
    return Path(folder) / mesh_relpath(code)


def grasps_path(folder: str | Path, code: str) -> Path:
    return Path(folder) / "grasps" / f"{code}.npz"


TRAJECTORIES = "trajectories"   # SymOpt's recorded optimisation trajectories, <folder>/trajectories/<code>.npz
EXTRA_FOLDERS = (TRAJECTORIES,)  # per-object folders besides grasps/ and objects/ (DatasetWriter.write's extra)


def trajectory_path(folder: str | Path, code: str) -> Path:
    return Path(folder) / TRAJECTORIES / f"{code}.npz"


def entry_path(folder: str | Path, code: str) -> Path:
    """The per-object entry json: its presence marks the object finished (the one definition)."""
    return Path(folder) / "grasps" / f"{code}.json"


def json_default(x):
    """``json.dumps(default=...)`` for numpy scalars and arrays and paths."""
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def to_json(value):
    """``value`` as it reads back from JSON (tuples become lists, numpy scalars numbers)."""
    return json.loads(json.dumps(value, default=json_default))


RUN_PACKAGES = ("dhagrasp-warp", "warp-lang", "torch", "numpy", "trimesh")


def versions(packages: tuple[str, ...] = RUN_PACKAGES) -> dict[str, str]:
    """Installed versions of ``packages`` (distribution names) and Python, for a run's manifest."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "missing"
    return out

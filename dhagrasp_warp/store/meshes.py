"""Finding an input object's mesh by its code."""

from __future__ import annotations

from pathlib import Path

from ..objects import USD_SUFFIXES
from .errors import DatasetError

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb") + USD_SUFFIXES


def find_mesh(mesh_root: str | Path, code: str) -> Path:
    """``<root>/<code>/`` (DexGraspNet meshdata) or ``<root>/<code>.<obj|stl|ply|off|glb|usd|usda|usdc|usdz>``."""
    root = Path(mesh_root)
    if not root.is_dir():
        raise DatasetError(f"{root}: mesh folder is missing")
    if (root / code).is_dir():
        return root / code
    for suffix in MESH_SUFFIXES:
        if (root / f"{code}{suffix}").is_file():
            return root / f"{code}{suffix}"
    raise DatasetError(f"object {code}: no mesh under {root} (looked for {code}/ and {code}.obj|stl|ply|off|glb|usd*)")

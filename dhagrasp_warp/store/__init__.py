"""The dataset store: one reader and one writer of the project's dataset folder, atomic writes, and
the anchors' formats (DexGraspNet, BimanGrasp) as a reader/writer pair each.

- :mod:`.layout`: the folder layout (entry path, mesh and grasp paths), format constants, versions
- :mod:`.atomic`: atomic writes (bytes, text, npz) with the user's umask
- :mod:`.reader`: :class:`Dataset`, :func:`load_grasps`, :func:`read_npz`, :func:`check_poses`
- :mod:`.writer`: :class:`DatasetWriter` (layout, resume, "kept 0", manifest, the output rule)
- :mod:`.npy`, :mod:`.dexgraspnet`, :mod:`.bimangrasp`, :mod:`.convert`: the anchors' formats
- :mod:`.merge`: :func:`merge_datasets` (dataset folders of one kind into one)

Names are loaded on first use, so ``import dhagrasp_warp.store`` stays light.
"""

from __future__ import annotations

import importlib

_NAMES = {
    "DatasetError": "errors",
    "atomic_write": "atomic", "atomic_write_bytes": "atomic", "atomic_write_text": "atomic",
    "atomic_write_npz": "atomic", "atomic_save_npz": "atomic",
    "FORMAT": "layout", "VERSION": "layout", "POSE_DIM": "layout", "entry_path": "layout",
    "grasps_path": "layout", "mesh_path": "layout", "trajectory_path": "layout", "TRAJECTORIES": "layout", "versions": "layout", "RUN_PACKAGES": "layout",
    "Dataset": "reader", "check_poses": "reader", "load_grasps": "reader", "read_npz": "reader",
    "read_json": "reader", "read_manifest": "reader",
    "DatasetWriter": "writer", "write_manifest": "writer", "refuse_own_input": "writer",
    "check_checkpoint": "writer",
    "find_mesh": "meshes",
    "read_npy_list": "npy", "write_npy_list": "npy",
    "read_dexgraspnet": "dexgraspnet", "write_dexgraspnet": "dexgraspnet", "dexgraspnet_entries": "dexgraspnet",
    "read_bimangrasp": "bimangrasp", "write_bimangrasp": "bimangrasp", "bimangrasp_entries": "bimangrasp",
    "export_dataset": "convert", "import_files": "convert", "merge_datasets": "merge",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

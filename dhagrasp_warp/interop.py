"""The anchors' grasp files (DexGraspNet's and BimanGrasp's pickled .npy lists): the public names
of :mod:`dhagrasp_warp.store.dexgraspnet`, :mod:`~dhagrasp_warp.store.bimangrasp` and
:mod:`~dhagrasp_warp.store.convert`, kept here for existing callers."""

from __future__ import annotations

from .store.bimangrasp import (BIMANGRASP_SAME_SIGN, bimangrasp_entries, read_bimangrasp, to_bimangrasp_left,
                               write_bimangrasp)
from .store.convert import export_dataset, import_files
from .store.dexgraspnet import dexgraspnet_entries, read_dexgraspnet, write_dexgraspnet
from .store.npy import read_npy_list, write_npy_list

__all__ = ["BIMANGRASP_SAME_SIGN", "bimangrasp_entries", "dexgraspnet_entries", "export_dataset", "import_files",
           "read_bimangrasp", "read_dexgraspnet", "read_npy_list", "to_bimangrasp_left", "write_bimangrasp",
           "write_dexgraspnet", "write_npy_list"]

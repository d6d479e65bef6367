"""OpenUSD scene export: grasps, grids, SymOpt trajectories and validation motion (docs/usd.md).

``pxr`` is imported only when a stage is written or checked.
"""

from .check import validate_stage
from .export import SceneError, export_grasps, write_trajectory, write_validation
from .options import StageOptions
from .from_dataset import export_dataset

__all__ = ["SceneError", "StageOptions", "export_dataset", "export_grasps", "validate_stage",
           "write_trajectory", "write_validation"]

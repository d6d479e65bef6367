"""dhagrasp-warp: dual-hand dexterous grasps on Warp kernels and Newton.

Importing the package is light: torch, warp, trimesh and numpy are loaded by
the modules that use them; pxr, matplotlib, newton and mujoco only where needed.
"""

__version__ = "0.1.0"

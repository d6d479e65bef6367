"""The physics settings a USD stage is written with (:class:`StageOptions`); no ``pxr`` here, so that
building options stays light. :mod:`~dhagrasp_warp.scenes.stage` writes them, and
:mod:`~dhagrasp_warp.scenes.export` checks and re-exports them."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class StageOptions:
    """Physics settings written into the stage (anchor protocol defaults, DESIGN.md)."""

    friction: float = 1.0  # static and dynamic, hands and object alike
    object_density: float = 1000.0  # kg/m^3 (BimanGrasp; DexGraspNet used 500)
    approximation: str = "convexHull"  # object colliders: convexHull (per connected piece),
    # none (the triangle mesh), convexDecomposition (the whole mesh; Newton needs coacd for it)
    drive_stiffness: float = 1000.0  # joint position drive, N m / rad (written per degree)
    drive_damping: float = 0.0  # N m s / rad
    fixed_hands: bool = True  # a FixedJoint ties each palm to the world


APPROXIMATIONS = ("none", "convexHull", "convexDecomposition", "meshSimplification", "boundingCube",
                  "boundingSphere")

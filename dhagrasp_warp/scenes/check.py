"""Validate a written stage with OpenUSD's own checkers.

usd-core 25.x and later check stages with the UsdValidation framework (what ``usdchecker``
runs: stage metadata, composition, geometry subsets, material bindings, and the UsdPhysics
rigid body, collider, joint and articulation checkers); older releases only have
``UsdUtils.ComplianceChecker``, used when UsdValidation is absent.
"""

from __future__ import annotations


def validate_stage(path: str) -> list[str]:
    """Errors and warnings OpenUSD reports for the stage at ``path``; empty when it is clean."""
    from pxr import Usd

    try:
        from pxr import UsdValidation
    except ImportError:
        from pxr import UsdUtils

        checker = UsdUtils.ComplianceChecker(arkit=False, skipARKitRootLayerCheck=False,
                                             rootPackageOnly=False, skipVariants=False)
        checker.CheckCompliance(str(path))
        return list(checker.GetErrors()) + list(checker.GetFailedChecks())
    stage = Usd.Stage.Open(str(path))
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetType().displayName}: {e.GetName()}: {e.GetMessage()}" for e in errors]

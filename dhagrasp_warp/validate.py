"""Alias of :mod:`dhagrasp_warp.sim.validate`, so that ``python -m dhagrasp_warp.validate DATASET`` works."""

from .sim.validate import (  # noqa: F401
    PartStore, main, outcomes, read_dataset, source_sets, validate_dataset, validate_sets,
)

if __name__ == "__main__":
    raise SystemExit(main())

"""Alias of :mod:`dhagrasp_warp.sim.validate`, so that ``python -m dhagrasp_warp.validate DATASET`` works."""

from .sim.validate import main, read_dataset, validate_dataset, validate_sets  # noqa: F401

if __name__ == "__main__":
    raise SystemExit(main())

"""A projection (not a measurement) of the full DexGraspNet conversion and its validation, from a measured
SymOpt run and a measured validation run.

    python benchmarks/projection.py SYMOPT_DATASET VALIDATION_FOLDER [--gpus 1 8] [--ray-efficiency 0.92]

Reads the SymOpt dataset's ``manifest.json`` (proposals, kept, wall time, device) and the validation
folder's ``validation.json`` (trials, wall time of the batches, device) and scales them to DexGraspNet's
size (the paper's DualHands-Full source: 1.32 M right-hand grasps of 5,355 objects, about 250 a file over
five scales, so about 12,500 same-scale proposals an object, 5,355 x 5 x 50^2 = 67 M in all). Assumes
the measured rates hold at that scale and that the yield (kept / proposals) and the number of frictions
are those of the measured runs; N GPUs through the Ray path (one task per object,
``docs/scale-out.md``) divide the time by N x ``--ray-efficiency`` (1.84x on 2 CPU cores measured on
2026-12-16: 0.92). Prints one row per GPU count.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

OBJECTS = 5355            # DexGraspNet objects
GRASPS = 1_320_000        # DexGraspNet right-hand grasps
SCALES = 5                # object scales per DexGraspNet file; pairs are formed within a scale
DIRECTIONS = 6            # gravity directions per trial set


def _load(path: Path, name: str) -> dict:
    f = path / name
    if not f.is_file():
        raise SystemExit(f"{f}: missing")
    return json.loads(f.read_text())


def full_proposals(objects: int = OBJECTS, grasps: int = GRASPS, scales: int = SCALES) -> float:
    """Same-scale (right, left) pairs of all of DexGraspNet, its grasps spread evenly over objects and scales."""
    per_scale = grasps / objects / scales
    return objects * scales * per_scale ** 2


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("symopt", type=Path, help="a SymOpt dataset folder (its manifest.json)")
    p.add_argument("validation", type=Path, help="a validation folder (its validation.json)")
    p.add_argument("--gpus", type=int, nargs="+", default=[1, 8])
    p.add_argument("--ray-efficiency", type=float, default=0.92, help="speed-up per added worker (default: %(default)s)")
    a = p.parse_args(argv)
    m, v = _load(a.symopt, "manifest.json"), _load(a.validation, "validation.json")
    t = m["totals"]
    if not t.get("proposals") or not m.get("wall_time") or not v.get("trials") or not v.get("wall_time_s"):
        raise SystemExit("projection: the runs hold no proposals, trials or time")
    symopt_rate = t["proposals"] / m["wall_time"]
    yield_ = t["kept"] / t["proposals"]
    trials_rate = v["trials"] / v["wall_time_s"]
    frictions = len(v["frictions"])
    proposals = full_proposals()
    kept = proposals * yield_
    trials = kept * frictions * DIRECTIONS
    print(f"projection, not a measurement: DexGraspNet ({OBJECTS:,} objects, {GRASPS / 1e6:.2f} M grasps, "
          f"{proposals / 1e6:.0f} M same-scale proposals)")
    print(f"measured: SymOpt {symopt_rate:,.3g} proposals/s of wall time on {m.get('device')} "
          f"(yield {100 * yield_:.1f} %: {kept / 1e6:.2f} M kept pairs), validation {trials_rate:,.3g} trials/s "
          f"on {v.get('device')} ({frictions} frictions x {DIRECTIONS} directions: {trials / 1e6:.0f} M trials)")
    print(f"{'GPUs':>4} {'SymOpt h':>9} {'validation h':>12} {'total h':>8} {'days':>6}")
    for n in a.gpus:
        speed = 1.0 if n == 1 else n * a.ray_efficiency
        hs, hv = proposals / symopt_rate / speed / 3600, trials / trials_rate / speed / 3600
        print(f"{n:4d} {hs:9.1f} {hv:12.1f} {hs + hv:8.1f} {(hs + hv) / 24:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

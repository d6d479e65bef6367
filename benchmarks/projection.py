"""A projection (not a measurement) of the full DexGraspNet conversion and its validation, from a measured
SymOpt run and a measured validation rate.

    python benchmarks/projection.py SYMOPT_DATASET VALIDATION_FOLDER [--gpus 1 8] [--ray-efficiency 0.92]
    python benchmarks/projection.py SYMOPT_DATASET --trials-per-s 255 --frictions 6

Reads the SymOpt dataset's ``manifest.json`` (sources, proposals, kept, wall time, device) and the
validation folder's ``validation.json`` (trials, wall time of the batches, frictions, device), or a
validation rate given as ``--trials-per-s`` (e.g. a ``bench_validate.py --sweep`` figure), and scales them to
DexGraspNet's size (the paper's DualHands-Full source: 1.32 M right-hand grasps of 5,355 objects, about 250
a file over five scales) **by sources**: SymOpt's time and kept pairs per right-hand source of the measured
run, times 1.32 M. A source's work grows with the sources of its object and scale (every same-scale pair is
a proposal, after the source filter), so the SymOpt run must have used every source of real objects of
DexGraspNet's size (no ``--max-sources``; the DexGraspNet sample has about 223 an object); the script refuses
a run made with ``--max-sources``. (Scaling DexGraspNet's 5,355 x 5 x 50^2 = 67 M same-scale pairs by
proposals/s, as this script did before 2026-12-25, overstates the work: proposals are counted after the
source filter, 13,504 of the sample's 48,203 pairs.) Assumes the measured rates hold at that scale, and the
kept pairs a source and the number of frictions of the measured runs; N GPUs through the Ray path (one task
per object, ``docs/scale-out.md``) divide the time by N x ``--ray-efficiency`` (1.84x on 2 CPU cores measured
on 2026-12-16: 0.92). Prints one row per GPU count.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

OBJECTS = 5355            # DexGraspNet objects
GRASPS = 1_320_000        # DexGraspNet right-hand grasps
DIRECTIONS = 6            # gravity directions per trial set


def _bad(message: str):
    """Bad input: one line, exit code 2."""
    print(f"projection.py: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def _load(path: Path, name: str) -> dict:
    f = path / name
    if not f.is_file():
        _bad(f"{f}: missing")
    try:
        return json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        _bad(f"{f}: not JSON ({e})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("symopt", type=Path, help="a SymOpt dataset folder (its manifest.json), every source of its objects")
    p.add_argument("validation", type=Path, nargs="?", help="a validation folder (its validation.json)")
    p.add_argument("--trials-per-s", type=float, help="the validation rate instead of a folder's")
    p.add_argument("--frictions", type=int, default=6, help="with --trials-per-s: frictions a grasp (default: 6)")
    p.add_argument("--gpus", type=int, nargs="+", default=[1, 8])
    p.add_argument("--ray-efficiency", type=float, default=0.92, help="speed-up per added worker (default: %(default)s)")
    a = p.parse_args(argv)
    if (a.validation is None) == (a.trials_per_s is None):
        p.error("give a validation folder or --trials-per-s, one of them")
    m = _load(a.symopt, "manifest.json")
    t = m["totals"]
    if not t.get("sources") or not m.get("wall_time"):
        _bad(f"{a.symopt}: the run holds no sources or time")
    if m.get("config", {}).get("max_sources") is not None:
        _bad(f"{a.symopt}: made with --max-sources {m['config']['max_sources']}; a projection by sources needs "
             "every source of its objects")
    if a.validation is not None:
        v = _load(a.validation, "validation.json")
        if not v.get("trials") or not v.get("wall_time_s"):
            _bad(f"{a.validation}: the run holds no trials or time")
        trials_rate, frictions, vdev = v["trials"] / v["wall_time_s"], len(v["frictions"]), v.get("device")
    else:
        if a.trials_per_s <= 0 or a.frictions < 1:
            p.error("--trials-per-s and --frictions must be positive")
        trials_rate, frictions, vdev = a.trials_per_s, a.frictions, "as given"
    seconds_a_source = m["wall_time"] / t["sources"]
    kept = GRASPS * t["kept"] / t["sources"]
    trials = kept * frictions * DIRECTIONS
    print(f"projection, not a measurement: DexGraspNet ({OBJECTS:,} objects, {GRASPS / 1e6:.2f} M right-hand grasps), "
          f"by sources")
    print(f"measured: SymOpt {t['sources']:,} sources in {m['wall_time']:.0f} s on {m.get('device')} "
          f"({t['proposals']:,} proposals, {t['kept']:,} kept: {t['kept'] / t['sources']:.2f} a source, "
          f"{kept / 1e6:.2f} M kept pairs), validation {trials_rate:,.4g} trials/s ({vdev}; {frictions} frictions x "
          f"{DIRECTIONS} directions: {trials / 1e6:.0f} M trials)")
    print(f"{'GPUs':>4} {'SymOpt h':>9} {'validation h':>12} {'total h':>8} {'days':>6}")
    for n in a.gpus:
        speed = 1.0 if n == 1 else n * a.ray_efficiency
        hs, hv = GRASPS * seconds_a_source / speed / 3600, trials / trials_rate / speed / 3600
        print(f"{n:4d} {hs:9.1f} {hv:12.1f} {hs + hv:8.1f} {(hs + hv) / 24:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

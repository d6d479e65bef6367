"""Grasp-holding validation of a dataset in Newton: six gravity directions x a friction sweep.

``python -m dhagrasp_warp.validate DATASET`` (or ``dhagrasp validate DATASET``): this module is the
command (arguments, progress, printed table); the library is :mod:`dhagrasp_warp.sim.validate`
(trials, backends, resume store), its Ray path :mod:`dhagrasp_warp.sim.distributed` and its files
:mod:`dhagrasp_warp.sim.report`. Every (grasp, friction, direction) trial is one world of a batched
model; a grasp succeeds at a friction when all six directions pass. See docs/validation.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import cli
from .distributed import TaskFailures, init_ray
from .sim.backends import BACKENDS
from .sim.distributed import validate_ray
from .sim.pack import DEFAULT_PACK, PACKS
from .sim.report import write_report
from .sim.scene import DIRECTIONS, DRIVE_LIMITS, SimSettings
from .sim.validate import (  # noqa: F401  (the library names this command used to export)
    PAPER_FRICTIONS, PartStore, ValidationResult, outcomes, read_dataset, run_key, source_sets, stored_values,
    validate_dataset, validate_sets, values_of,
)


def _floats(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from e
    if not values or not all(v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected comma-separated positive numbers, got {text!r}")
    return values


PROG = "python -m dhagrasp_warp.validate"


def build_parser() -> argparse.ArgumentParser:
    p = cli.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("dataset", help="dataset folder (manifest.json, objects/, grasps/)")
    p.add_argument("--friction", type=_floats, default=list(PAPER_FRICTIONS),
                   help="comma-separated friction coefficients (default: 0.5,1.0,1.5,2.0,2.5,3.0)")
    p.add_argument("--out", default=None, help="output folder (default: DATASET/validation)")
    cli.add_device(p, None, "Warp device: cpu, cuda, cuda:N (default: Warp's default)")
    p.add_argument("--backend", choices=sorted(BACKENDS), default="newton",
                   help="newton: batched Newton worlds (GPU or CPU); mujoco-c: MuJoCo's C engine, one trial at a time")
    p.add_argument("--max-worlds", type=cli.positive_int, default=4096, help="worlds per batched model (memory)")
    p.add_argument("--pack", choices=PACKS, default=DEFAULT_PACK,
                   help="objects: each batched model holds up to --max-worlds trials of any objects and scales; "
                        "object: one model per object and scale (MuJoCo C and --ray always run per object); "
                        "groups: one model per object and scale where it fills half a model, the smaller ones "
                        "packed (Newton converts one world of a one-object model: a faster build; "
                        "default: %(default)s)")
    cli.add_max_grasps(p, "at most this many grasps per object (default: all)")
    p.add_argument("--duration", type=cli.positive_float, default=SimSettings.duration, help="seconds per trial")
    p.add_argument("--substeps", type=cli.positive_int, default=SimSettings.substeps,
                   help="steps per 1/60 s frame (default %(default)s; 12 simulated 1.21x faster and changed 0.9 %% of "
                   "the Table II verdicts on the DexGraspNet sample, docs/performance.md)")
    p.add_argument("--single-contact", action="store_true",
                   help="one contact a convex geom pair (MuJoCo's multiccd off; default: up to 4, the protocol's): "
                        "1.08x on one H200, 0.38 %% of the Table II verdicts changed on the DexGraspNet sample, "
                        "docs/performance.md")
    p.add_argument("--density", type=cli.positive_float, default=SimSettings.density, help="object density (kg/m^3)")
    p.add_argument("--iterations", type=cli.positive_int, default=SimSettings.iterations,
                   help="MuJoCo solver iterations")
    p.add_argument("--no-graph", action="store_true", help="step eagerly on CUDA (no CUDA graph)")
    p.add_argument("--squeeze", type=cli.non_negative_float, default=0.0,
                   help="DexGraspNet's squeeze depth in m, e.g. 0.001, computed here (replaces a stored squeeze; "
                        "default: %(default)s, none)")
    p.add_argument("--solver", choices=("mujoco", "xpbd", "featherstone"), default="mujoco",
                   help="Newton solver (docs/validation.md: mujoco agrees with MuJoCo C)")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="one Ray task per --chunk grasps (a GPU each where the cluster has GPUs), on this machine or "
                        "the cluster at ADDRESS; finished chunks are kept in OUT/parts-*/ and a rerun does the rest")
    p.add_argument("--chunk", type=cli.positive_int, default=64, help="grasps per Ray task (default: %(default)s)")
    p.add_argument("--drive-limit", choices=DRIVE_LIMITS, default="none",
                   help="none: unbounded drive torques; actuator: limited to robot0's actuator forcerange "
                        "(0.72-0.9 N m on the fingers)")
    p.add_argument("--grasp-targets", action="store_true",
                   help="drive to the grasp's own angles even where the dataset stores squeeze poses")
    p.add_argument("--sources", action="store_true",
                   help="also validate the single-hand baseline (the pairs' right-hand source grasps) and "
                        "show its rows beside the dual-hand ones")
    p.add_argument("--record", type=cli.non_negative_int, default=0, metavar="N",
                   help="write the object's motion of the first N trials to OUT/motion/ (scenes export --motion; "
                        "default: %(default)s, none)")
    p.add_argument("--force", action="store_true",
                   help="discard finished batches in OUT/parts*/ made with other settings instead of refusing")
    return p


def settings_from_args(args: argparse.Namespace) -> SimSettings:
    """The simulation settings the command's options name (the rest: SimSettings' defaults)."""
    return SimSettings(duration=args.duration, substeps=args.substeps, density=args.density,
                       iterations=args.iterations, solver=args.solver, squeeze=args.squeeze,
                       cuda_graph=not args.no_graph, drive_limit=args.drive_limit,
                       stored_squeeze=not args.grasp_targets, multiccd=not args.single_contact)


def explain(result: ValidationResult) -> str:
    """What the printed success rates mean and how many trials they rest on."""
    n, f, k = len(result.codes), len(result.frictions), len(set(result.codes))
    s = result.settings
    return (f"Success rate = share of the {n} grasps ({k} object{'s' * (k != 1)}) that pass all "
            f"{len(DIRECTIONS)} gravity directions at that friction: {len(DIRECTIONS)} trials per grasp and friction, "
            f"{f} frictions, {result.trial_count} trials in all, {s.duration:g} s each. A trial passes under 'ours' "
            f"if the object moved less than {100 * s.max_translation:g} cm and turned less than "
            f"{s.max_rotation_deg:g} deg, under 'anchors' if some hand-object contact remains at the end.")


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    cli.start(args, args.device, backend="warp")
    cli.check_in_path(args.dataset, "DATASET", "dir")
    out = args.out or f"{args.dataset.rstrip('/')}/validation"
    cli.check_out_dir(out)
    read_dataset(args.dataset)  # bad files: one line now, not after a progress bar
    balance = stored_values(args.dataset, "mu_balance")   # SymOpt's balance numbers, for balance.md
    if args.sources:
        source_sets(args.dataset)  # sources that cannot be found: the same, before the dual-hand run

    from tqdm import tqdm

    settings = settings_from_args(args)
    baseline = None
    if args.ray and (args.sources or args.record):
        raise ValueError("--sources and --record run without --ray")
    if args.ray:
        init_ray(args.ray)
        try:
            result = validate_ray(args.dataset, out, args.friction, settings, args.device, args.max_worlds,
                                  args.max_grasps, args.backend, args.chunk)
        except TaskFailures as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            return 1
    else:
        runs = [False] + ([True] if args.sources else [])
        stores = [PartStore(Path(out) / ("parts-sources" if src else "parts"),
                            run_key(args.friction, settings, args.backend, args.max_worlds, args.max_grasps,
                                    "sources" if src else "dataset", args.pack), args.force) for src in runs]
        results = []
        for src, store in zip(runs, stores):
            with tqdm(unit="grasp", desc="validating sources" if src else "validating") as bar:
                results.append(validate_dataset(
                    args.dataset, args.friction, settings, args.device, args.max_worlds, args.max_grasps,
                    args.backend, bar.update, store, 0 if src else args.record, Path(out) / "motion", src,
                    args.pack))
        result, baseline = results[0], (results[1] if args.sources else None)
    mu = None if balance is None else values_of(result, balance)
    table = write_report(result, out, baseline, mu)
    print(table)
    print(explain(result))
    print(f"wrote {out}/")
    print(f"plot: {out}/success.png (success % per friction, both rules)")
    if result.overflow_count:
        print(f"{PROG}: warning: {result.overflow_count} of {result.trial_count} trials ran out of the solver's contact "
              f"or constraint room (nconmax {settings.nconmax}, njmax {settings.njmax} a world) and dropped some: "
              f"their outcomes are not to be trusted (trials.npz: overflow)", file=sys.stderr)
    if mu is not None:
        print(f"by SymOpt's balance test: {out}/balance.md and balance.png (success of the grasps whose mu_balance "
              "is at most each cut-off)")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.validate``; bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())

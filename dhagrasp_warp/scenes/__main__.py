"""``python -m dhagrasp_warp.scenes export|check ...``: USD scenes of a dataset's grasps."""

from __future__ import annotations

import sys

from dhagrasp_warp import cli

PROG = "python -m dhagrasp_warp.scenes"


def build_parser() -> cli.ArgumentParser:
    parser = cli.ArgumentParser(prog=PROG, description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="write grasps, a SymOpt trajectory or a validation trial as USD")
    ex.add_argument("dataset", help="dataset folder (manifest.json, objects/, grasps/)")
    ex.add_argument("--object", required=True, help="object code")
    ex.add_argument("--grasps", default="0", help="an index (3), a range (0:16) or a list (1,4,9)")
    ex.add_argument("--out", required=True, help="output .usda / .usd / .usdc")
    ex.add_argument("--trajectory", action="store_true", help="animate trajectories/<code>.npz (SymOpt steps)")
    ex.add_argument("--motion", help="npz of one validation trial's object motion (object_positions, object_quats)")
    ex.add_argument("--contact-key", help="array of the grasp file with per-vertex contact maps")
    ex.add_argument("--spacing", type=cli.positive_float, help="grid spacing (m); default from the scene's size")
    ex.add_argument("--fps", type=cli.positive_float, help="time codes per second (default 30 trajectories, 60 motion)")
    ex.add_argument("--friction", type=cli.non_negative_float, default=1.0, help="friction coefficient of the colliders")
    ex.add_argument("--density", type=cli.positive_float, default=1000.0, help="object density (kg/m^3)")
    ex.add_argument("--approximation", default="convexHull",
                    help="object colliders: convexHull (per connected piece), none, convexDecomposition")
    ex.add_argument("--free-hands", action="store_true", help="no FixedJoint between palms and the world")
    ck = sub.add_parser("check", help="validate a stage with OpenUSD's checkers (exit code 1 if it finds problems)")
    ck.add_argument("stage", help="a .usda / .usd / .usdc file")
    return parser


@cli.command(PROG)
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    cli.start(args)

    if args.command == "check":
        cli.check_in_path(args.stage, "STAGE", "file")
        from .check import validate_stage

        problems = validate_stage(args.stage)
        print("\n".join(problems) or f"{args.stage}: no errors")
        return 1 if problems else 0

    cli.check_dataset(args.dataset, [args.object])
    cli.check_out_file(args.out)
    if args.motion:
        cli.check_in_path(args.motion, "--motion", "file")
    from .from_dataset import export_dataset, parse_selection
    from .stage import StageOptions

    options = StageOptions(friction=args.friction, object_density=args.density,
                           approximation=args.approximation, fixed_hands=not args.free_hands)
    path = export_dataset(args.dataset, args.out, args.object, parse_selection(args.grasps),
                          trajectory=args.trajectory, motion=args.motion, contact_key=args.contact_key,
                          options=options, spacing=args.spacing, fps=args.fps)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

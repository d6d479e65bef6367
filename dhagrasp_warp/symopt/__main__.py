"""``python -m dhagrasp_warp.symopt``: single right-hand grasps -> a dual-hand dataset folder."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from .. import cli
from ..distributed import TaskFailures, init_ray
from ..pool import usable_cores
from ..store.errors import DatasetError
from .core import SymOptConfig

D = SymOptConfig()
SYNC_EVERY_CUDA = 8   # --sync-every on CUDA: steps between the stream's host syncs


def build_parser() -> argparse.ArgumentParser:
    p = cli.ArgumentParser(
        prog=PROG,
        description="SymOpt (DHAGrasp Sec. III): mirror right-hand grasps across each object's pseudo-symmetry "
                    "plane, pair every right with every mirrored left grasp, drop pairs whose hands interpenetrate, "
                    "optimise the rest with Adam on E = l_phh E_phh + l_pho E_pho, and write a dataset folder. "
                    "With no --grasps it runs on the built-in demo set and its shipped seed grasps. "
                    "Rerunning with the same --out resumes: finished objects are skipped.")
    io = p.add_argument_group("input and output")
    io.add_argument("--grasps", help="source grasps: a dataset folder of this project (manifest.json), or a folder "
                                     "of DexGraspNet <code>.npy files (needs --meshes and --trust-pickle)")
    io.add_argument("--meshes", help="object meshes for DexGraspNet input: meshdata layout (<code>/coacd/"
                                     "decomposed.obj) or a flat folder of <code>.obj|stl|ply|off|glb|usd")
    io.add_argument("--trust-pickle", action="store_true",
                    help="allow reading pickled .npy files (pickles can run code: only for files you trust)")
    io.add_argument("--out", default="out/symopt", help="dataset folder to write (default: %(default)s)")
    cli.add_objects(io)
    io.add_argument("--max-objects", type=cli.positive_int, help="at most this many objects (after --objects)")
    io.add_argument("--max-sources", type=cli.positive_int,
                    help="use only the first N source grasps of each object (quick looks)")
    cli.add_any_size(io)
    io.add_argument("--skip-bad", action="store_true",
                    help="skip objects whose input is bad (listed in the manifest with the reason) instead of stopping")
    io.add_argument("--force", action="store_true",
                    help="redo an --out made with other settings (its finished objects are run again)")
    io.add_argument("--retry-empty", action="store_true",
                    help="run again the finished objects that kept no grasp (by default a rerun skips them)")
    io.add_argument("--save-trajectories", type=cli.non_negative_int, default=0, metavar="K",
                    help="write trajectories/<code>.npz: the optimisation of the first K pairs of each object, "
                         "every --trajectory-every steps (scenes export --trajectory, the viewer; default: 0, none)")
    io.add_argument("--trajectory-every", type=cli.positive_int, default=5, metavar="N",
                    help="steps between recorded trajectory frames (default: %(default)s)")
    io.add_argument("--no-progress", action="store_true", help="no progress bars")
    io.add_argument("--stream-objects", type=cli.positive_int, default=1, metavar="K",
                    help="prepare K objects at a time and optimise all their pairs in one stream of full batches "
                         "(finished pairs leave, waiting pairs of any object take their rows; the same results); "
                         "with --ray one task per K objects (default: %(default)s, each object on its own)")
    io.add_argument("--workers", type=cli.positive_int, default=None, metavar="N",
                    help="processes for the balance test's linear programs (the same results for any N; default: "
                         "every core of this machine, 1 a task with --ray)")
    io.add_argument("--sync-every", type=cli.positive_int, default=None, metavar="N",
                    help="with --stream-objects: the host learns which pairs stopped (and refills their rows) "
                         "once every N steps, stopped rows staying masked in between; the same results for any "
                         "N, fewer host round trips on a GPU (default: %d on CUDA, 1 on the CPU)" % SYNC_EVERY_CUDA)
    io.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                    help="one Ray task per object, or per --stream-objects group (a GPU each with --device cuda, else a "
                         "CPU core): on this machine, "
                         "or on the cluster at ADDRESS (e.g. auto, ray://head:10001); see docs/scale-out.md")
    run = p.add_argument_group("optimisation")
    run.add_argument("--device", default="cpu", help="cpu or cuda[:N] (default: %(default)s)")
    run.add_argument("--batch-size", type=cli.positive_int, default=D.batch_size, help="pairs per batch (default: %(default)s)")
    run.add_argument("--hand-grid", type=cli.positive_float, default=None, metavar="MM",
                     help="step of the hand links' distance grids in millimetres: the same results for any step; a "
                          "finer one builds longer, once a run, and spares more of E_phh's mesh queries (default: 1 on "
                          "CUDA, 2 on the CPU; docs/performance.md measures 0.5 on an H200)")
    run.add_argument("--seed", type=int, default=D.seed, help="seed of the surface samples (default: %(default)s)")
    run.add_argument("--max-steps", type=cli.positive_int, default=D.max_steps,
                     help="Adam steps at most per pair; a pair not within the threshold by then is discarded (default: "
                     "%(default)s; 60 kept 7 %% fewer pairs of the DexGraspNet sample in 0.6x the time on the 2-core "
                     "CPU, docs/performance.md)")
    run.add_argument("--stall-steps", type=cli.non_negative_int, default=D.stall_steps, metavar="N",
                     help="a pair whose sampled depth has not reached a new low in N Adam steps stops there, not kept "
                          "(default: %(default)s, off; docs/performance.md measures what 60 saves and loses)")
    run.add_argument("--lr", type=cli.positive_float, default=D.lr, help="Adam step size (default: %(default)s)")
    run.add_argument("--lambda-phh", type=cli.non_negative_float, default=D.lambda_phh, help="weight of E_phh (default: %(default)s)")
    run.add_argument("--lambda-pho", type=cli.non_negative_float, default=D.lambda_pho, help="weight of E_pho (default: %(default)s)")
    run.add_argument("--depth-threshold", type=cli.positive_float, default=D.depth_threshold,
                     help="keep a pair once no hand point is deeper than this (m) in the object or the other hand "
                          "(default: %(default)s, the anchors' 1.5 mm)")
    run.add_argument("--discard-depth", type=cli.positive_float, default=D.discard_depth,
                     help="discard pairs whose initial hand-hand depth exceeds this (m) (default: %(default)s)")
    run.add_argument("--source-pen", type=cli.positive_float, default=D.source_pen,
                     help="drop source grasps whose DexGraspNet E_pen (object points inside the collision capsules, "
                          "summed, m) is at least this (default: %(default)s, DexGraspNet's filter)")
    run.add_argument("--hand-points", type=cli.positive_int, default=D.hand_points,
                     help="surface points per hand for the energies (default: %(default)s)")
    run.add_argument("--object-points", type=cli.positive_int, default=D.n_object_points,
                     help="object surface samples for the mirror plane and source filter (default: %(default)s)")
    run.add_argument("--energy", choices=("contact", "paper"), default=D.energy,
                     help="contact: the paper's E plus the capped fingertip contact term lambda_dis E_dis; paper: the "
                          "paper's E = l_phh E_phh + l_pho E_pho alone (Eq. 1-3, for the ablation) (default: %(default)s)")
    run.add_argument("--lambda-dis", type=cli.non_negative_float, default=D.lambda_dis,
                     help="weight of the contact term E_dis with --energy contact (default: %(default)s)")
    run.add_argument("--contact-cap", type=cli.positive_float, default=D.contact_cap,
                     help="E_dis counts fingertip points at most this far (m) outside the object (default: %(default)s)")
    run.add_argument("--squeeze-depth", type=cli.non_negative_float, default=D.squeeze_depth,
                     help="store each hand's squeeze pose, every contact link this far (m) into the object, as "
                          "validation's drive target (default: %(default)s, DexGraspNet's 1 mm; 0: none)")
    run.add_argument("--no-full-check", action="store_true",
                     help="keep pairs on the sampled points alone, without the full-geometry acceptance test")
    run.add_argument("--full-spacing", type=cli.positive_float, default=D.full_spacing,
                     help="edge step (m) of the full check's dense hand and object points (default: %(default)s)")
    run.add_argument("--full-face-spacing", type=cli.positive_float, default=D.full_face_spacing,
                     help="face-grid step (m) of the full check's dense hand points (default: %(default)s)")
    run.add_argument("--refine-object-spacing", type=cli.non_negative_float, default=D.refine_object_spacing,
                     metavar="M", help="the full check's refinement rounds also push the object's vertices and edge "
                          "samples, this far apart (m), out of the hands (E_poh) (default: %(default)s; 0: hand points "
                          "only)")
    run.add_argument("--lambda-poh", type=cli.positive_float, default=D.lambda_poh,
                     help="weight of E_poh in the refinement rounds (default: %(default)s)")
    run.add_argument("--refine-steps", type=cli.positive_int, default=D.refine_steps,
                     help="at most this many Adam steps in each of the full check's refinement rounds "
                          "(default: %(default)s)")
    run.add_argument("--no-contact-rule", action="store_true",
                     help="keep pairs without the contact rule (each hand touches the object with its thumb and another "
                          "finger on --min-contact-links links, on its collision primitives; for the ablation)")
    run.add_argument("--contact-tolerance", type=cli.positive_float, default=D.contact_tolerance,
                     help="a link touches the object when its collision primitives are this close (m) "
                          "(default: %(default)s, the simulator's contact gap)")
    run.add_argument("--min-contact-links", type=cli.positive_int, default=D.min_contact_links,
                     help="links of each hand that must touch the object, the thumb and one other finger among them "
                          "(default: %(default)s)")
    run.add_argument("--balance-friction", type=cli.non_negative_float, default=D.balance_friction, metavar="MU",
                     help="keep a pair only if its contacts (both hands' links touching the object, on their collision "
                          "primitives) can push on it in equilibrium with friction MU, every normal force at least "
                          "--balance-share of their mean (a squeeze they cannot balance pushes the object out); every "
                          "pair stores the least such MU as mu_balance; 0: keep all (default: %(default)s, half the "
                          "validation sweep's lowest friction)")
    run.add_argument("--balance-share", type=cli.fraction, default=D.balance_share, metavar="SHARE",
                     help="the balance test's least normal force of a contact, as a share of their mean "
                          "(default: %(default)s)")
    run.add_argument("--hold-contact", action="store_true",
                     help="the optimisation keeps the contact rule: E also pulls each link whose collision primitives are "
                          "within --contact-cap of the object to touching (E_dis on the primitives, weight "
                          "--lambda-hold), and a pair stops only once it meets the depth threshold and the rule")
    run.add_argument("--lambda-hold", type=cli.positive_float, default=D.lambda_hold,
                     help="weight of E_dis on the collision primitives with --hold-contact (default: %(default)s)")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _size_checked(src, any_size: bool):
    """``src`` whose ``load()`` refuses objects outside the hands' size range (objects.check_object_size)."""
    from ..objects import check_object_size

    def load():
        loaded = src.load()
        check_object_size(loaded[0], loaded[2], any_size)
        return loaded

    return replace(src, load=load)


PROG = "python -m dhagrasp_warp.symopt"


@cli.command(PROG)
def main(argv=None) -> int:
    args = parse_args(argv)
    cli.start(args, args.device)
    cli.check_out_dir(args.out)
    for option, path in (("--grasps", args.grasps), ("--meshes", args.meshes)):
        if path is not None:
            cli.check_in_path(path, option, "dir")
    from .run import dataset_sources, demo_sources, dexgraspnet_sources, run_symopt, symopt_writer

    cfg = SymOptConfig(lambda_phh=args.lambda_phh, lambda_pho=args.lambda_pho, lr=args.lr, max_steps=args.max_steps,
                       stall_steps=args.stall_steps,
                       depth_threshold=args.depth_threshold, discard_depth=args.discard_depth,
                       source_pen=args.source_pen, n_object_points=args.object_points, hand_points=args.hand_points,
                       batch_size=args.batch_size, seed=args.seed, max_sources=args.max_sources, energy=args.energy,
                       lambda_dis=args.lambda_dis, contact_cap=args.contact_cap, full_check=not args.no_full_check,
                       full_spacing=args.full_spacing, full_face_spacing=args.full_face_spacing,
                       refine_object_spacing=args.refine_object_spacing, lambda_poh=args.lambda_poh,
                       refine_steps=args.refine_steps,
                       squeeze_depth=args.squeeze_depth, contact_rule=not args.no_contact_rule,
                       contact_tolerance=args.contact_tolerance, min_contact_links=args.min_contact_links,
                       hold_contact=args.hold_contact, lambda_hold=args.lambda_hold,
                       balance_friction=args.balance_friction, balance_share=args.balance_share)
    if args.grasps is None:
        sources, inputs = demo_sources(args.objects), {"source": "built-in demo set"}
    elif (Path(args.grasps) / "manifest.json").is_file():
        sources, inputs = dataset_sources(args.grasps, args.objects), {"grasps": args.grasps}
    else:
        if args.meshes is None:
            raise DatasetError(f"{args.grasps}: DexGraspNet input needs --meshes")
        from ..hand import ShadowHand

        sources = dexgraspnet_sources(args.grasps, args.meshes, args.trust_pickle, ShadowHand("right"), args.objects)
        inputs = {"grasps": args.grasps, "meshes": args.meshes, "format": "dexgraspnet"}
    sources = sources[: args.max_objects] if args.max_objects else sources
    sources = [_size_checked(s, args.any_size) for s in sources]
    paths = [p for p in (args.grasps, args.meshes) if p]
    symopt_writer(args.out, cfg, inputs, paths, args.force, args.retry_empty)   # the output rule, before Ray
    if args.ray:
        init_ray(args.ray)
    try:
        report = run_symopt(sources, args.out, cfg, device=args.device, skip_bad=args.skip_bad, inputs=inputs,
                            progress=not args.no_progress, input_paths=paths, force=args.force,
                            retry_empty=args.retry_empty, ray=bool(args.ray),
                            record=(args.trajectory_every if args.save_trajectories else 0, args.save_trajectories),
                            stream_objects=args.stream_objects,
                            sync_every=args.sync_every or (SYNC_EVERY_CUDA if args.device.startswith("cuda") else 1),
                            workers=args.workers or usable_cores(),
                            hand_grid=args.hand_grid and args.hand_grid * 1.0e-3)
    except TaskFailures as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    t = report.totals
    stalled = f", {t['stalled']} stalled" if "stalled" in t else ""   # the stall test was on
    print(f"SymOpt on {args.device}: {len(report.objects)} objects, {t['sources']} sources "
          f"({t['sources_dropped']} dropped), {t['proposals']} proposals, {t['discarded']} discarded, "
          f"{t['optimised']} optimised{stalled}, {t['kept']} kept, mean steps {t['mean_steps']:.1f}, "
          f"{t['proposals_per_s']:.3g} proposals per second of optimisation, {report.wall_time:.0f} s wall; "
          f"{len(report.skipped)} skipped; {len(report.empty)} kept 0"
          f"{' (rerun with --retry-empty to try them again)' if report.empty else ''} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Grasp-holding validation throughput: batched Newton worlds vs MuJoCo C, and solver agreement.

    python benchmarks/bench_validate.py --device cuda --worlds 512,2048,8192
    python benchmarks/bench_validate.py --device cpu            # small defaults
    python benchmarks/bench_validate.py --dataset DIR --device cuda --agreement 72
    python benchmarks/bench_validate.py --sweep DIR --device cuda     # the Table II sweep of a dataset
    python benchmarks/bench_validate.py --sweep DIR --device cpu      # small defaults
    python benchmarks/bench_validate.py --sweep DIR --device cuda --trace   # where one step of a packed model goes

Trials come from ``--dataset`` (its first object's grasps, repeated to fill the worlds) or, by
default, from jittered two-palm pinches of a 4 cm box (some hold, some slip). Table 1: trials/s of
one batched model per world count (build and run timed apart; the first, compiling run is a
warm-up) and of MuJoCo C on one CPU core for the same trials. Table 2 (``--agreement N``): verdicts
of each Newton solver against MuJoCo C on N trials.

``--sweep DIR [DIR ...]``: the Table II job itself on dataset folders (e.g. the DexGraspNet sample's and the
demo set's SymOpt output together), all their objects and scales, through
``validate_sets`` (the command's path), once per packing in the same process: ``objects`` (models of
up to ``--max-worlds`` trials across objects and scales) and ``object`` (one model per object and
scale, the per-object baseline). Per packing: models built, trials, worlds simulated (with the copies
that fill short packed batches on CUDA), end-to-end seconds (files read
before), the host seconds spent building models and solvers and capturing CUDA graphs ("build"; by
default each batch is built while the last one simulates, so on CUDA most of it is hidden:
``--packs objects/serial,objects`` times both) and the rest, trials/s of the whole and without the build, the most
device memory one batch held (Warp's pool, CUDA), and the verdicts' agreement with the baseline.
On the CPU the defaults are small (1 grasp per object, friction 1.0, 0.1 s trials). mujoco_warp
compiles its kernels anew for every new world count (cached on disk afterwards), and that compile
lands in the first round's build seconds; ``--repeat 2`` shows a second round with warm kernels.
A ``--packs`` entry ``objects@256:64`` runs the packed path with 256 constraint rows and 64 contacts a world
(the defaults: 1,024 and 256); the overflowed-trials column counts the trials that ran out of them.
``objects+tolerance=1e-6+jacobian=sparse`` changes those SimSettings fields (solver options, substeps, ...)
for that entry: its verdicts against the first entry's say what the change costs. ``objects/fresh`` builds every
batch anew; by default a batch of the same layout as a finished one (the next grasps of one object) takes its
scene, rewritten (the "models built / reused" column).
``--repeat-grasps K`` runs each object's grasps K times over (a throughput figure only, its verdicts repeated),
so that a small sample's (object, scale) groups reach a full DexGraspNet object's size (~1,460 pairs, ~10,400
Table II trials a group): the models of such a job are nearly all one group's, which Newton converts one world of.
``--sweep ... --trace``: instead of the sweep, one step of its first packed model, settled into the grasps,
broken down by mujoco_warp's stages (its event tracer, CUDA) and by kernel (torch.profiler, CUDA), with the
solver's iterations (a step lasts as long as its slowest world's), constraint rows and contacts a world; and the
model's build, its host seconds by part (Newton's replicate and finalize, the solver's conversion); on CUDA
also the backend's build alone and while the batch simulates, and where it waits.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import fields as fields_of, replace
from pathlib import Path

import numpy as np

from dhagrasp_warp.sim.backends import NewtonBackend
from dhagrasp_warp.sim.hand_model import MIRROR
from dhagrasp_warp.store.errors import DatasetError
from dhagrasp_warp.sim.scene import BatchedScene, SimSettings, TrialBatch, object_geometry
from dhagrasp_warp.sim.pack import PACKS, plan_batches
from dhagrasp_warp.sim.validate import (PAPER_FRICTIONS, batch_trials, batch_worlds, default_fill, drive_targets,
                                        outcomes, read_dataset, trial_batch, validate_sets)

FRICTIONS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)


def pinch_trials(n_grasps: int, seed: int = 0):
    """A 4 cm box between two palms, palm placement and finger angles jittered per grasp."""
    import trimesh

    rng = np.random.default_rng(seed)
    S = np.diag([-1.0, 1.0, 1.0])
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    right, left = [], []
    for _ in range(n_grasps):
        t = np.array([0.0301, -0.011, -0.038]) + rng.normal(0.0, [0.002, 0.005, 0.005])
        q = np.clip(rng.normal(0.0, 0.1, 22), 0.0, 0.3)
        right.append(np.concatenate([t, R[:, 0], R[:, 1], q]))
        RL = S @ R @ MIRROR
        left.append(np.concatenate([S @ t, RL[:, 0], RL[:, 1], q]))
    box = trimesh.creation.box(extents=[0.04] * 3)
    return box.vertices, box.faces, np.array(right), np.array(left)


def load_trials(dataset: str | None, n_grasps: int, density: float):
    if dataset is None:
        v, f, right, left = pinch_trials(n_grasps)
        return object_geometry(v, f, density), right, left
    gs = read_dataset(dataset)[0]
    rows = np.flatnonzero(gs.scale == gs.scale[0])
    take = rows[np.arange(n_grasps) % len(rows)]
    left = None if gs.left_pose is None else gs.left_pose[take]
    return object_geometry(gs.vertices * gs.scale[0], gs.faces, density, gs.code), gs.right_pose[take], left


def time_newton(geometry, trials: TrialBatch, settings: SimSettings, device: str):
    import warp as wp

    t0 = time.perf_counter()
    scene = BatchedScene(geometry, trials, settings, device)
    wp.synchronize_device(device)
    t1 = time.perf_counter()
    poses, touch = scene.run()
    wp.synchronize_device(device)
    return t1 - t0, time.perf_counter() - t1, poses, touch


def time_mujoco_c(geometry, trials: TrialBatch, settings: SimSettings):
    from dhagrasp_warp.sim.reference import MujocoReference

    t0 = time.perf_counter()
    poses, touch = MujocoReference(geometry, trials.sides, settings).run(trials)
    return time.perf_counter() - t0, poses, touch


def subset(trials: TrialBatch, n: int) -> TrialBatch:
    k = slice(0, n)
    return TrialBatch(trials.right_pose[k], None if trials.left_pose is None else trials.left_pose[k],
                      trials.gravity_dir[k], trials.friction[k], trials.right_target[k],
                      None if trials.left_target is None else trials.left_target[k])


def sweep(args) -> None:
    """Table 3: the Table II sweep of ``args.sweep`` per packing (see the module docstring)."""
    if args.repeat_grasps < 1:
        raise SystemExit(f"bench_validate: --repeat-grasps must be at least 1, got {args.repeat_grasps}")
    cpu = args.device == "cpu"
    limit = args.limit if args.limit is not None else (1 if cpu else None)
    default = "1.0" if cpu else ",".join(map(str, PAPER_FRICTIONS))
    frictions = [float(f) for f in (args.frictions or default).split(",")]
    duration = args.duration if args.duration is not None else (0.1 if cpu else 2.0)
    max_worlds = args.max_worlds or (4096 if not cpu else 6 * len(frictions) * 2)
    settings = SimSettings(duration=duration, cuda_graph=not args.no_graph)
    sets = []
    for folder in args.sweep:
        try:
            sets += read_dataset(folder)
        except DatasetError as e:   # e.g. a small run that kept no pair
            print(f"skipped {folder}: {e}")
    if not sets:
        raise SystemExit("bench_validate: no grasps in " + " ".join(args.sweep))
    if limit is not None:
        sets = [s.rows(slice(None, limit)) for s in sets]
    if args.repeat_grasps > 1:   # throughput at a full object's size: the same grasps, K times over
        sets = [s.rows(np.tile(np.arange(len(s.right_pose)), args.repeat_grasps)) for s in sets]
    grasps = sum(len(s.right_pose) for s in sets)
    scales = sum(len(np.unique(s.scale)) for s in sets)
    print(f"{len(sets)} objects, {scales} (object, scale) groups, {grasps} grasps, {len(frictions)} frictions: "
          f"{grasps * 6 * len(frictions)} trials of {settings.steps} steps; --max-worlds {max_worlds}; {args.device}")
    if args.trace:
        return trace_step(args, sets, frictions, settings, max_worlds)
    few = [s.rows(slice(None, 1)) for s in sets[:2]]
    variants = [_variant(v, settings) for v in args.packs.split(",")]
    warm = {repr((pack, s)): (pack, replace(s, duration=s.dt * 4)) for _, pack, _, s in variants}
    for pack, s in warm.values():  # compile every kernel the paths and settings use, untimed
        validate_sets(few, frictions[:1], s, args.device, 6 * len(few), pack=pack)
    print("\n| packing | batches | models built / reused | trials | worlds simulated | end-to-end s | build s | rest s "
          f"| trials/s end to end | trials/s without build | peak device MiB | overflowed trials | verdicts equal to "
          f"{variants[0][0]} % | max abs. displacement diff. m |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    base = None
    for name, pack, modes, s in [v for _ in range(args.repeat) for v in variants]:
        backend = NewtonBackend(reuse="fresh" not in modes)
        fill = "fill" in modes or default_fill(pack, args.device)
        t0 = time.perf_counter()
        r = validate_sets(sets, frictions, s, args.device, max_worlds, backend=backend, pack=pack,
                          overlap="serial" not in modes, fill=fill)
        total = time.perf_counter() - t0
        agree = diff = "-"
        if base is None:
            base = r
        else:
            same = np.r_[(r.ours == base.ours).ravel(), (r.anchors == base.anchors).ravel()]
            agree = f"{100 * same.mean():.2f}"
            diff = f"{np.abs(r.displacement - base.displacement).max():.2g}"
        plan = plan_batches(sets, 6 * len(frictions), max_worlds, pack)
        worlds = sum(batch_worlds(plan, 6 * len(frictions), max_worlds, pack, fill))
        run = total - r.build_time
        print(f"| {name} | {len(plan)} | {backend.builds} / {backend.rewrites} | {r.trial_count} | {worlds} | "
              f"{total:.1f} | {r.build_time:.1f} | {run:.1f} | "
              f"{r.trial_count / total:.1f} | {r.trial_count / run:.1f} | {r.peak_device_bytes / 2**20:.0f} | "
              f"{r.overflow_count} | {agree} | {diff} |", flush=True)


def _variant(text: str, settings: SimSettings) -> tuple:
    """A --packs entry PACK[/serial][/fresh][/fill][@NJMAX:NCONMAX][+FIELD=VALUE ...] -> (text, pack, modes,
    settings): "objects/serial" builds each batch only after the last one's result; "/fresh" builds every batch
    anew (no scene reused for a batch of the same layout); "/fill" fills short batches (the default on CUDA
    only); "@256:64" gives the solver 256 constraint rows and 64 contacts a world; "+tolerance=1e-6+substeps=12"
    changes those SimSettings fields."""
    head, *fields = text.split("+")
    head, _, room = head.partition("@")
    pack, *modes = head.split("/")
    if pack not in PACKS or not set(modes) <= {"serial", "fresh", "fill"}:
        raise SystemExit(f"bench_validate: --packs entry {text!r}: expected PACK[/serial][/fresh][/fill]"
                         f"[@NJMAX:NCONMAX][+FIELD=VALUE], PACK one of {PACKS}")
    changes = {}
    if room:
        njmax, _, nconmax = room.partition(":")
        changes.update(njmax=njmax, nconmax=nconmax or settings.nconmax)
    kinds = {f.name: type(getattr(settings, f.name)) for f in fields_of(settings)}
    for item in fields:
        name, _, value = item.partition("=")
        if name not in kinds or not value:
            raise SystemExit(f"bench_validate: --packs entry {text!r}: {item!r} is not FIELD=VALUE of a SimSettings "
                             f"field ({', '.join(kinds)})")
        changes[name] = value
    try:
        settings = replace(settings, **{k: _parse(kinds[k], v) for k, v in changes.items()})
    except ValueError as e:
        raise SystemExit(f"bench_validate: --packs entry {text!r}: {e}") from None
    return text, pack, frozenset(modes), settings


def _parse(kind: type, value):
    return value.lower() in ("1", "true", "yes") if kind is bool and isinstance(value, str) else kind(value)


def _merge_trace(total: dict, trace: dict) -> dict:
    """Sum mujoco_warp event traces ({name: (times ms, sub-trace)}) of several replays, name by name."""
    for name, (times, sub) in trace.items():
        old, old_sub = total.get(name, ((0.0,) * len(times), {}))
        total[name] = (tuple(a + b for a, b in zip(old, times)), _merge_trace(old_sub, sub))
    return total


def _print_trace(trace: dict, steps: int, whole: float, indent: int = 0) -> None:
    for name, (times, sub) in sorted(trace.items(), key=lambda kv: -sum(kv[1][0])):
        ms = sum(times) / steps
        print(f"{'  ' * indent}{name}: {ms:.3f} ms ({100 * ms / whole:.0f} %)")
        _print_trace(sub, steps, whole, indent + 1)


def trace_step(args, sets, frictions, settings, max_worlds: int) -> None:
    """Where one solver step of the first packed batch goes: the scene settles for ``--trace-warm`` seconds
    of simulation, then one step is captured and replayed ``--trace-steps`` times; on CUDA mujoco_warp's
    own event tracer times each of its stages (per step, summed over the replays), and the solver's
    iterations, constraint rows and contacts are read. On the CPU the counts alone."""
    import warp as wp

    batch = plan_batches(sets, 6 * len(frictions), max_worlds, "objects")[0]
    poses = [drive_targets(g, settings) for g in sets]
    objects, trials = batch_trials(batch, sets, poses, {}, frictions, settings)
    warm = replace(settings, duration=args.trace_warm)
    geometry = objects if len(objects) > 1 else objects[0]
    few = trials.take(np.arange(min(36, trials.world_count)))
    build_profile(lambda: BatchedScene(geometry, few, warm, args.device))   # compiles what a build launches, untimed
    scene, mixed = build_profile(lambda: BatchedScene(geometry, trials, warm, args.device), show=True)
    if len(objects) > 1:   # Newton converts one world of a model whose worlds share one mesh set, each world otherwise
        print(f"the same {trials.world_count} worlds all of its first object and scale ({len(objects[0].hulls)} hulls, "
              f"not padded to {max(len(g.hulls) for g in objects)}; a model of --pack groups):")
        one = replace(trials, object_index=None)
        BatchedScene(objects[0], one.take(np.arange(few.world_count)), warm, args.device)   # untimed, as above
        _, alone = build_profile(lambda: BatchedScene(objects[0], one, warm, args.device), show=True)
        print(f"the packed model's build / the one-object model's: {mixed / alone:.2f}x")
    scene.run()   # settled into the grasp: the contacts of a trial's steady state
    device, n = wp.get_device(args.device), args.trace_steps
    d = scene.solver.mjw_data
    niter = []
    trace = {}
    if device.is_cuda:
        from mujoco_warp._src.warp_util import EventTracer   # what mujoco_warp's testspeed --event_trace uses

        with EventTracer() as tracer:
            with wp.ScopedCapture(device=device) as capture:
                scene.advance(1)
            t0 = time.perf_counter()
            for _ in range(n):
                wp.capture_launch(capture.graph)
                wp.synchronize_device(device)
                trace = _merge_trace(trace, tracer.trace())
                niter.append(d.solver_niter.numpy())
            wall = (time.perf_counter() - t0) / n * 1e3
    else:
        t0 = time.perf_counter()
        for _ in range(n):
            scene.advance(1)
            niter.append(d.solver_niter.numpy())
        wall = (time.perf_counter() - t0) / n * 1e3
    niter = np.stack(niter)
    nefc = d.nefc.numpy()
    print(f"\none step of {trials.world_count} worlds ({len(objects)} objects and scales) after {args.trace_warm:g} s, "
          f"{n} steps on {device.alias}: {wall:.2f} ms a step (with a host sync each), "
          f"{trials.world_count / wall * 1e3:,.0f} world-steps/s")
    print(f"solver iterations a world: mean {niter.mean():.1f}, the batch's most {niter.max(axis=1).mean():.1f} "
          f"(a step runs until its slowest world converges); constraint rows mean {nefc.mean():.0f}, "
          f"most {nefc.max()} of njmax {d.njmax}; contacts {int(d.nacon.numpy()[0]) / trials.world_count:.1f} a "
          f"world ({int(d.nacon.numpy()[0])} of naconmax {d.naconmax})")
    if trace:
        whole = sum(sum(t) for t, _ in trace.values()) / n
        print(f"mujoco_warp's stages (event times, per step; {whole:.3f} ms in all):")
        _print_trace(trace, n, whole)
    if device.is_cuda:   # the kernels of eager steps by GPU time (torch.profiler sees Warp's kernels by name)
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_step import profile_steps

        profile_steps(lambda: scene.advance(1), n)
        del scene
        build_while_simulating(geometry, trials, settings, args.device)


BUILD_PARTS = ("replicate", "finalize", "_write_trials", "_make_solver", "_convert_to_mjc", "put_data")
# where a BatchedScene's host seconds go (cProfile's cumulative times; the last two are parts of the solver's)


def profiled(build):
    """``build()`` under cProfile: (its result, wall seconds synchronized,
    {(file, line, name): (self s, cumulative s)})."""
    import cProfile
    import pstats

    import warp as wp

    profiler = cProfile.Profile()
    t0 = time.perf_counter()
    profiler.enable()
    out = build()
    profiler.disable()
    wp.synchronize()
    wall = time.perf_counter() - t0
    return out, wall, {key: (row[2], row[3]) for key, row in pstats.Stats(profiler).stats.items()}


def build_profile(build, show: bool = False):
    """``build()`` under cProfile: (its result, wall seconds); with ``show``, they and the cumulative seconds of
    BUILD_PARTS are printed."""
    out, wall, cumulative = profiled(build)
    if show:
        parts = {name: 0.0 for name in BUILD_PARTS}
        for (_, _, func), (_, seconds) in cumulative.items():
            if func in parts:
                parts[func] = max(parts[func], seconds)
        print(f"\nthe model's build: {wall:.2f} s (host, synchronized); cumulative seconds of its parts: "
              + ", ".join(f"{name} {seconds:.2f}" for name, seconds in parts.items()))
    return out, wall


def build_while_simulating(geometry, trials, settings, device) -> None:
    """The backend's build of a batch (``prepare``: model, solver, CUDA graph, on its side stream) alone and
    while the same batch simulates (its full duration, queued as a sweep queues it): the wall seconds, and the
    functions whose own (self) seconds grew most, i.e. where the build waits (cProfile on Python 3.12 also sees
    the thread that queues the simulation's steps, blocked in ``capture_launch`` while the launch queue is full)."""
    backend = NewtonBackend(reuse=False)   # a build each time: a scene of the same layout would be waited for
    build = lambda: backend.prepare(geometry, trials, settings, device)  # noqa: E731
    running = build()   # first: what the build compiles is compiled before the timed builds
    _, alone, before = profiled(build)
    running.launch()
    _, busy, during = profiled(build)
    t0 = time.perf_counter()
    running.result()
    print(f"\nbuild of {trials.world_count} worlds: {alone:.2f} s alone, {busy:.2f} s while the batch simulates "
          f"(its result {time.perf_counter() - t0:.2f} s after); grown most:")
    grown = sorted(((during[k][0] - before.get(k, (0.0,))[0], k) for k in during), reverse=True)[:10]
    for extra, key in grown:
        file, line, func = key
        print(f"  +{extra:.2f} s  {func}  ({Path(file).name}:{line}; self {before.get(key, (0.0,))[0]:.2f} s, "
              f"cumulative {before.get(key, (0.0, 0.0))[1]:.2f} s alone)")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--worlds", default=None,
                   help="comma-separated world counts (default: 36 on cpu, 576,2304,9216 on cuda)")
    p.add_argument("--dataset", default=None)
    p.add_argument("--duration", type=float, default=None, help="seconds per trial (default 2; 0.25 on cpu)")
    p.add_argument("--mujoco-c-trials", type=int, default=36, help="trials timed in MuJoCo C")
    p.add_argument("--agreement", type=int, default=0, help="trials for the solver-agreement table (0: skip)")
    p.add_argument("--solvers", default="mujoco,xpbd")
    p.add_argument("--no-graph", action="store_true", help="step eagerly on CUDA (no CUDA graph)")
    p.add_argument("--sweep", default=None, nargs="+", metavar="DIR",
                   help="the Table II sweep of these dataset folders together (all objects and scales), per packing")
    p.add_argument("--packs", default="object,objects",
                   help=f"packings for --sweep, in this order (of {','.join(PACKS)}; the first is the baseline the "
                        "verdicts are compared with; '<pack>/serial': without building the next batch while one "
                        "simulates; '/fresh': every batch built, none reused; '/fill': short batches filled, as on "
                        "CUDA; '<pack>@NJMAX:NCONMAX': the solver's constraint rows and contacts a world)")
    p.add_argument("--repeat", type=int, default=1,
                   help="--sweep: run the packings this many times (later rounds: every world count compiled)")
    p.add_argument("--limit", type=int, default=None, help="--sweep: grasps per object (default: all; 1 on cpu)")
    p.add_argument("--repeat-grasps", type=int, default=1, metavar="K",
                   help="--sweep: each object's grasps (after --limit) K times over, for groups of a full DexGraspNet "
                        "object's size (default: %(default)s)")
    p.add_argument("--frictions", default=None, help="--sweep: comma-separated (default: Table II's; 1.0 on cpu)")
    p.add_argument("--max-worlds", type=int, default=None,
                   help="--sweep: worlds per model (default: the command's 4096; 2 grasps' trials on cpu)")
    p.add_argument("--trace", action="store_true",
                   help="--sweep: where a solver step of the first packed batch goes (mujoco_warp's event tracer on "
                        "CUDA; iterations, rows and contacts anywhere), instead of the sweep")
    p.add_argument("--trace-warm", type=float, default=0.2, help="--trace: seconds simulated first (default 0.2)")
    p.add_argument("--trace-steps", type=int, default=20, help="--trace: steps timed (default 20)")
    args = p.parse_args(argv)
    if args.sweep is not None:
        return sweep(args)

    cpu = args.device == "cpu"
    worlds = [int(w) for w in (args.worlds or ("36" if cpu else "576,2304,9216")).split(",")]
    duration = args.duration if args.duration is not None else (0.25 if cpu else 2.0)
    settings = SimSettings(duration=duration, cuda_graph=not args.no_graph)
    n_grasps = -(-max(worlds + [args.agreement, args.mujoco_c_trials]) // (6 * len(FRICTIONS)))
    geometry, right, left = load_trials(args.dataset, n_grasps, settings.density)
    all_trials = trial_batch(right, left, FRICTIONS)
    print(f"{len(geometry.hulls)} object hulls, {'two hands' if left is not None else 'one hand'}, "
          f"{settings.steps} steps of {settings.dt * 1e3:.2f} ms per trial")

    warm_up = SimSettings(duration=settings.dt * 4, cuda_graph=settings.cuda_graph)
    time_newton(geometry, subset(all_trials, 6), warm_up, args.device)  # compiles the kernels
    print("| backend | device | worlds | build s | run s | trials/s |\n|---|---|---|---|---|---|")
    for w in worlds:
        build, run, _, _ = time_newton(geometry, subset(all_trials, w), settings, args.device)
        print(f"| newton mujoco_warp | {args.device} | {w} | {build:.1f} | {run:.2f} | {w / run:.1f} |", flush=True)
    n = min(args.mujoco_c_trials, all_trials.world_count)
    run, _, _ = time_mujoco_c(geometry, subset(all_trials, n), settings)
    print(f"| MuJoCo C (1 core) | cpu | 1 x {n} | - | {run:.2f} | {n / run:.1f} |")

    if args.agreement:
        trials = subset(all_trials, args.agreement)
        _, ref_poses, ref_touch = time_mujoco_c(geometry, trials, settings)
        ref_moved, ref_turned = outcomes(ref_poses, geometry.com)
        ref_ours = (ref_moved < settings.max_translation) & (ref_turned < settings.max_rotation_deg)
        print("\n| solver | trials | ours agrees % | anchors agrees % | median abs. diff. displacement mm | trials/s |")
        print("|---|---|---|---|---|---|")
        for solver in args.solvers.split(","):
            s = SimSettings(duration=duration, solver=solver, cuda_graph=not args.no_graph)
            _, run, poses, touch = time_newton(geometry, trials, s, args.device)
            moved, turned = outcomes(poses, geometry.com)
            ours = (moved < s.max_translation) & (turned < s.max_rotation_deg)
            diff = np.nanmedian(np.abs(moved - ref_moved)) * 1e3 if np.isfinite(moved).any() else float("nan")
            print(f"| {solver} | {len(ours)} | {100 * np.mean(ours == ref_ours):.1f} | "
                  f"{100 * np.mean(touch == ref_touch):.1f} | {diff:.2f} | {len(ours) / run:.1f} |", flush=True)


if __name__ == "__main__":
    main()

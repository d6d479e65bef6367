"""Grasp-holding validation of a dataset in Newton: six gravity directions x a friction sweep.

``python -m dhagrasp_warp.sim.validate DATASET`` (or ``python -m dhagrasp_warp.validate``).
Every (grasp, friction, direction) trial is one world of a batched Newton model (one model per
object and scale, chunked to ``max_worlds``). Verdicts per trial: the anchors' rule (some hand-object
contact remains at the end) and ours (the object moved less than 2 cm and turned less than 15
degrees). A grasp succeeds at a friction when all six directions pass. See docs/validation.md.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np

from .scene import DIRECTIONS, POSE_DIM, SimSettings, TrialBatch, object_geometry

PAPER_FRICTIONS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)


@dataclass
class GraspSet:
    """One object's grasps: normalised mesh (physical = vertices * scale) and poses in its frame."""

    code: str
    vertices: np.ndarray
    faces: np.ndarray
    right_pose: np.ndarray  # (N, 31)
    left_pose: np.ndarray | None  # (N, 31), None for single-hand grasps
    scale: np.ndarray  # (N,)


@dataclass
class ValidationResult:
    """Per-trial outcomes, shaped (grasps, frictions, 6 directions), in dataset order."""

    codes: list[str]  # object code of each grasp
    grasp_index: np.ndarray  # (N,) row in its object's grasp file
    frictions: np.ndarray  # (F,)
    displacement: np.ndarray  # (N, F, 6) metres moved by the centre of mass
    rotation_deg: np.ndarray  # (N, F, 6)
    contact: np.ndarray  # (N, F, 6) bool
    settings: SimSettings
    wall_time: float = 0.0
    device: str = "cpu"

    @property
    def ours(self) -> np.ndarray:
        s = self.settings
        return (self.displacement < s.max_translation) & (self.rotation_deg < s.max_rotation_deg)

    @property
    def anchors(self) -> np.ndarray:
        return self.contact

    def success(self, rule: str = "ours") -> np.ndarray:
        """(N, F) bool: the grasp passes in all six directions under ``rule`` ("ours" or "anchors")."""
        return (self.ours if rule == "ours" else self.anchors).all(axis=2)

    @property
    def trial_count(self) -> int:
        return int(np.prod(self.contact.shape))


def read_dataset(folder) -> list[GraspSet]:
    """The grasp sets of a dataset folder (manifest, objects/, grasps/); clear errors on bad input."""
    import trimesh

    from ..dataset import Dataset, DatasetError

    ds = Dataset(folder)
    if not ds.codes:
        raise DatasetError(f"{folder}: the dataset lists no objects")
    sets = []
    for code in ds.codes:
        path = ds.mesh_path(code)
        g = ds.grasps(code)
        mesh = trimesh.load(path, force="mesh", process=False)
        if len(mesh.faces) == 0:
            raise DatasetError(f"{path}: mesh of object {code!r} has no faces")
        sets.append(GraspSet(code, np.asarray(mesh.vertices), np.asarray(mesh.faces), g["right_pose"],
                             g.get("left_pose"), g["scale"]))
    if sum(len(s.right_pose) for s in sets) == 0:
        raise DatasetError(f"{folder}: the dataset holds no grasps")
    return sets


def trial_batch(right: np.ndarray, left: np.ndarray | None, frictions) -> TrialBatch:
    """Worlds in grasp-major order: grasp, then friction, then the six directions."""
    n, f = len(right), len(frictions)
    rep = 6 * f
    return TrialBatch(
        np.repeat(right, rep, axis=0), None if left is None else np.repeat(left, rep, axis=0),
        np.tile(DIRECTIONS, (n * f, 1)), np.tile(np.repeat(np.asarray(frictions, np.float64), 6), n),
    )


def outcomes(poses: np.ndarray, com: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre-of-mass displacement and rotation angle (degrees) of final poses that started at identity."""
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat(poses[:, 3:7])
    moved = np.linalg.norm(poses[:, :3] + rot.apply(com) - com, axis=1)
    return moved, np.degrees(rot.magnitude())


def simulate(geometry, trials: TrialBatch, settings: SimSettings, device=None, backend: str = "newton"):
    """(W, 7) final object poses and (W,) contact flags from Newton (batched) or MuJoCo C ("mujoco-c")."""
    if backend == "mujoco-c":
        from .reference import MujocoReference

        return MujocoReference(geometry, trials.sides, settings).run(trials)
    from .scene import BatchedScene

    return BatchedScene(geometry, trials, settings, device).run()


def validate_sets(sets: list[GraspSet], frictions=PAPER_FRICTIONS, settings: SimSettings | None = None,
                  device=None, max_worlds: int = 4096, backend: str = "newton", progress=None) -> ValidationResult:
    """Run every grasp x friction x direction trial of ``sets``; ``progress(n)`` is called per chunk."""
    settings = settings or SimSettings()
    if backend not in ("newton", "mujoco-c"):
        raise ValueError(f"backend must be 'newton' or 'mujoco-c', got {backend!r}")
    frictions = np.asarray(frictions, np.float64)
    if frictions.ndim != 1 or len(frictions) == 0 or (frictions < 0).any() or not np.isfinite(frictions).all():
        raise ValueError(f"frictions must be a non-empty list of finite values >= 0, got {frictions}")
    per_grasp = 6 * len(frictions)
    if max_worlds < per_grasp:
        raise ValueError(f"max_worlds={max_worlds} cannot hold one grasp's {per_grasp} trials")
    start = time.perf_counter()
    codes, index, moved, turned, contact = [], [], [], [], []
    for gs in sets:
        right = np.asarray(gs.right_pose, np.float64)
        left = None if gs.left_pose is None else np.asarray(gs.left_pose, np.float64)
        if right.ndim != 2 or right.shape[1] != POSE_DIM or (left is not None and left.shape != right.shape):
            raise ValueError(f"{gs.code}: poses must be (N, {POSE_DIM}) arrays of equal shape")
        for scale in np.unique(gs.scale):
            rows = np.flatnonzero(gs.scale == scale)
            geometry = object_geometry(gs.vertices * scale, gs.faces, settings.density, name=gs.code)
            for chunk in np.array_split(rows, int(np.ceil(len(rows) * per_grasp / max_worlds))):
                r, l = right[chunk], None if left is None else left[chunk]
                if settings.squeeze > 0:
                    from .squeeze import squeeze_poses

                    r, l = squeeze_poses(geometry, r, l, settings.squeeze, settings=settings)
                trials = trial_batch(r, l, frictions)
                poses, touch = simulate(geometry, trials, settings, device, backend)
                d, r = outcomes(poses, geometry.com)
                shape = (len(chunk), len(frictions), 6)
                moved.append(d.reshape(shape))
                turned.append(r.reshape(shape))
                contact.append(touch.reshape(shape))
                codes += [gs.code] * len(chunk)
                index.append(chunk)
                if progress is not None:
                    progress(len(chunk))
    return ValidationResult(codes, np.concatenate(index), frictions, np.concatenate(moved),
                            np.concatenate(turned), np.concatenate(contact), settings,
                            time.perf_counter() - start, _device_name(device, backend))


def _device_name(device, backend: str) -> str:
    if backend == "mujoco-c":
        return "cpu (MuJoCo C)"
    import warp as wp

    d = wp.get_device(device)
    return f"{d.alias} ({d.name})"


def validate_dataset(folder, frictions=PAPER_FRICTIONS, settings: SimSettings | None = None, device=None,
                     max_worlds: int = 4096, limit: int | None = None, backend: str = "newton",
                     progress=None) -> ValidationResult:
    """Validate the grasps of a dataset folder (at most ``limit`` grasps per object)."""
    sets = read_dataset(folder)
    if limit is not None:
        sets = [replace(s, right_pose=s.right_pose[:limit], scale=s.scale[:limit],
                        left_pose=None if s.left_pose is None else s.left_pose[:limit]) for s in sets]
    return validate_sets(sets, frictions, settings, device, max_worlds, backend, progress)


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
    from dhagrasp_warp import cli

    p = cli.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("dataset", help="dataset folder (manifest.json, objects/, grasps/)")
    p.add_argument("--friction", type=_floats, default=list(PAPER_FRICTIONS),
                   help="comma-separated friction coefficients (default: 0.5,1.0,1.5,2.0,2.5,3.0)")
    p.add_argument("--out", default=None, help="output folder (default: DATASET/validation)")
    cli.add_device(p, None, "Warp device: cpu, cuda, cuda:N (default: Warp's default)")
    p.add_argument("--backend", choices=("newton", "mujoco-c"), default="newton",
                   help="newton: batched Newton worlds; mujoco-c: MuJoCo's C engine, one trial at a time")
    p.add_argument("--max-worlds", type=cli.positive_int, default=4096, help="worlds per batched model (memory)")
    cli.add_max_grasps(p, "at most this many grasps per object (default: all)")
    p.add_argument("--duration", type=cli.positive_float, default=SimSettings.duration, help="seconds per trial")
    p.add_argument("--substeps", type=cli.positive_int, default=SimSettings.substeps, help="steps per 1/60 s frame")
    p.add_argument("--density", type=cli.positive_float, default=SimSettings.density, help="object density (kg/m^3)")
    p.add_argument("--iterations", type=cli.positive_int, default=SimSettings.iterations,
                   help="MuJoCo solver iterations")
    p.add_argument("--no-graph", action="store_true", help="step eagerly on CUDA (no CUDA graph)")
    p.add_argument("--squeeze", type=cli.non_negative_float, default=0.0,
                   help="DexGraspNet's squeeze depth in m, e.g. 0.001 (default: %(default)s, no squeeze)")
    p.add_argument("--solver", choices=("mujoco", "xpbd", "featherstone"), default="mujoco",
                   help="Newton solver (docs/validation.md: mujoco agrees with MuJoCo C)")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="one Ray task per --chunk grasps (a GPU each where the cluster has GPUs), on this machine or "
                        "the cluster at ADDRESS; finished chunks are kept in OUT/parts-*/ and a rerun does the rest")
    p.add_argument("--chunk", type=cli.positive_int, default=64, help="grasps per Ray task (default: %(default)s)")
    return p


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
    import sys

    from dhagrasp_warp import cli

    args = build_parser().parse_args(argv)
    cli.start(args, args.device, backend="warp")
    cli.check_in_path(args.dataset, "DATASET", "dir")
    out = args.out or f"{args.dataset.rstrip('/')}/validation"
    cli.check_out_dir(out)
    read_dataset(args.dataset)  # bad files: one line now, not after a progress bar

    from tqdm import tqdm

    from .report import write_report

    settings = SimSettings(duration=args.duration, substeps=args.substeps, density=args.density,
                           iterations=args.iterations, solver=args.solver, squeeze=args.squeeze,
                           cuda_graph=not args.no_graph)
    if args.ray:
        from ..distributed import TaskFailures, init_ray, validate_ray

        init_ray(args.ray)
        try:
            result = validate_ray(args.dataset, out, args.friction, settings, args.device, args.max_worlds,
                                  args.max_grasps, args.backend, args.chunk)
        except TaskFailures as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            return 1
    else:
        with tqdm(unit="grasp", desc="validating") as bar:
            result = validate_dataset(args.dataset, args.friction, settings, args.device, args.max_worlds,
                                      args.max_grasps, args.backend, bar.update)
    table = write_report(result, out)
    print(table)
    print(explain(result))
    print(f"wrote {out}/")
    print(f"plot: {out}/success.png (success % per friction, both rules)")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.validate``; bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from dhagrasp_warp import cli

    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())

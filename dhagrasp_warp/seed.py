"""Single-hand seed grasps for any mesh, DexGraspNet's formulation on the project's Warp kernels.

``python -m dhagrasp_warp.seed MESH... | --demo  --out DIR [--format dexgraspnet] [--pack FILE]``

For each object (at its physical size, vertices * scale): hands start around it (the grasp pocket
a few centimetres from its convex hull, palm facing it, joints near a relaxed grasp, jittered),
then a search minimises the energy of :mod:`dhagrasp_warp.seed_energy`, in rounds of ``batch``
hands until ``min_kept`` are kept; grasps that meet DexGraspNet's thresholds (E_pen < 1 mm,
E_dis < 5 mm) are kept. The search is Adam (default) or DexGraspNet's annealing
(:mod:`dhagrasp_warp.seed_search`; docs/seed.md compares them).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .collision import HandCollision
from .demo import demo_codes, demo_object, demo_objects, is_demo_code
from .distributed import TaskFailures, init_ray
from .hand import ShadowHand
from .objects import MeshError, load_object
from .runner import BAD_INPUT, run_groups, run_objects
from .store.atomic import atomic_write_npz, atomic_write_text
from .store.convert import export_dataset
from .store.errors import DatasetError
from .store.layout import mesh_relpath, versions
from .store.reader import Dataset, check_poses, read_npz
from .store.writer import DatasetWriter
from .energies import MeshSDF, MeshSDFSet
from .seed_energy import SeedEnergy, contact_points, initial_poses, measure
from .seed_search import SEARCH, SeedConfig


@dataclass
class SeedResult:
    """All optimised hands of one object: ``pose`` (B, 31), ``contact_points`` (B, n, 3) (the
    selected contacts on the hand, object frame), ``measures`` (name -> (B,)), ``kept`` (B,) bool,
    ``rounds`` run and wall ``seconds``."""

    code: str
    scale: float
    pose: np.ndarray
    contact_points: np.ndarray
    measures: dict[str, np.ndarray]
    kept: np.ndarray
    rounds: int = 1
    seconds: float = 0.0

    def kept_arrays(self) -> dict[str, np.ndarray]:
        """The kept grasps as a grasp file's arrays: right_pose, scale, and each measure."""
        k = self.kept
        return {"right_pose": self.pose[k], "scale": np.full(int(k.sum()), self.scale, dtype=self.pose.dtype),
                "contact_points": self.contact_points[k], **{name: m[k] for name, m in self.measures.items()}}


def keep(measures: dict, config: SeedConfig):
    """The keep rule (B,) bool: E_pen < max_pen, E_dis < max_dis (DexGraspNet's), E_fc < max_fc,
    E_spen < max_spen (ours)."""
    return ((measures["E_pen"] < config.max_pen) & (measures["E_dis"] < config.max_dis)
            & (measures["E_fc"] < config.max_fc) & (measures["E_spen"] < config.max_spen))


def check_config(config: SeedConfig, what: str = "seed config") -> None:
    """Raise ValueError naming the first bad setting."""
    if config.method not in SEARCH:
        raise ValueError(f"{what}: method must be one of {sorted(SEARCH)}, got {config.method!r}")
    for name in ("batch", "n_contacts", "object_points", "max_rounds", "batch_objects"):
        if getattr(config, name) < 1:
            raise ValueError(f"{what}: {name} must be >= 1, got {getattr(config, name)}")
    if config.steps < 0 or config.switch_proposals < 0 or config.min_kept < 0:
        raise ValueError(f"{what}: steps, switch_proposals and min_kept must be >= 0")
    if not 0 < config.standoff[0] <= config.standoff[1]:
        raise ValueError(f"{what}: standoff must be (lo, hi) with 0 < lo <= hi, got {config.standoff}")


def _check_object(obj, config: SeedConfig) -> None:
    check_config(config, obj.code)
    if not (isinstance(obj.scale, (int, float, np.floating)) and math.isfinite(obj.scale) and obj.scale > 0):
        raise ValueError(f"{obj.code}: scale must be a positive finite number, got {obj.scale!r}")
    size = float(np.ptp(obj.vertices, axis=0).max() * obj.scale)
    if not 0.005 <= size <= 1.0:
        warnings.warn(f"{obj.code}: the object is {size:.3g} m across (vertices * scale, metres); a hand "
                      f"grasps 5 mm - 1 m objects: check the mesh units or pass --scale", stacklevel=3)


def synthesize(obj, config: SeedConfig = SeedConfig(), hand: ShadowHand | None = None,
               progress=None) -> SeedResult:
    """Seed grasps of one ``ObjectMesh``, used at its physical size (vertices * scale): rounds of
    ``batch`` hands, until ``min_kept`` are kept or ``max_rounds`` ran. ``hand`` (a right
    ``ShadowHand``, default one on the CPU) sets the device; ``progress(n)`` is called per step."""
    return synthesize_objects([obj], config, hand, progress)[0]


def synthesize_objects(objects, config: SeedConfig = SeedConfig(), hand: ShadowHand | None = None,
                       progress=None) -> list[SeedResult]:
    """:func:`synthesize` for several objects in one batch: each round optimises ``batch`` hands of every
    object still short of ``min_kept`` together (rows of different objects in one search, each measured
    against its own mesh), so a step's launches serve them all. One random stream for the batch: the
    result is the same for the same objects in the same order and settings (one object: exactly
    :func:`synthesize`'s), not the same as seeding each alone. Each result's ``seconds`` is its share of
    the batch's wall time."""
    objects = list(objects)
    if not objects:
        raise ValueError("synthesize_objects: no objects")
    for obj in objects:
        _check_object(obj, config)
    hand = hand or ShadowHand()
    if hand.side != "right":
        raise ValueError(f"{objects[0].code}: seed grasps are right-hand grasps, got a {hand.side} hand")
    start = time.perf_counter()
    vertices = [obj.vertices * obj.scale for obj in objects]
    sdfs = [MeshSDF(v, obj.faces, hand.device, check_finite=False, name=obj.code) for v, obj in zip(vertices, objects)]
    energy = SeedEnergy(hand, sdfs[0])
    sdf_set = MeshSDFSet(sdfs, check_finite=False) if len(objects) > 1 else None
    collision = HandCollision(hand)
    points = torch.stack([torch.as_tensor(obj.sample_surface(config.object_points, seed=config.seed)[0] * obj.scale,
                                          dtype=hand.dtype, device=hand.device) for obj in objects])
    g = torch.Generator(device=hand.device).manual_seed(config.seed)
    n = len(objects)
    poses, points_on_hand, measures = ([[] for _ in range(n)] for _ in range(3))
    n_kept, rounds = [0] * n, [0] * n
    for r in range(config.max_rounds):
        active = [k for k in range(n) if r == 0 or n_kept[k] < config.min_kept]
        if not active:
            break
        pose = torch.cat([initial_poses(hand, vertices[k], config.batch, g, config.standoff, config.cone,
                                        config.joint_jitter) for k in active])
        contacts = torch.randint(len(energy.candidates.link), (len(pose), config.n_contacts),
                                 generator=g, device=hand.device)
        rows = torch.as_tensor(active, device=hand.device).repeat_interleave(config.batch)
        e = energy.on(sdf_set.bound(rows)) if sdf_set is not None else energy
        pose, contacts = SEARCH[config.method](e, pose, contacts, config, g, progress)
        pose = hand.clamp_joints(pose)
        m = measure(e, collision, points[rows] if sdf_set is not None else points[0], pose, contacts)
        on_hand = contact_points(hand.link_frames(pose), e.candidates, contacts).detach()
        kept = keep(m, config)
        for j, k in enumerate(active):
            cut = slice(j * config.batch, (j + 1) * config.batch)
            poses[k].append(pose[cut])
            points_on_hand[k].append(on_hand[cut])
            measures[k].append({name: v[cut] for name, v in m.items()})
            n_kept[k] += int(kept[cut].sum())
            rounds[k] += 1
    seconds = time.perf_counter() - start
    tried = sum(rounds)
    out = []
    for k, obj in enumerate(objects):
        mk = {name: torch.cat([r[name] for r in measures[k]]).cpu().numpy() for name in measures[k][0]}
        out.append(SeedResult(obj.code, float(obj.scale), torch.cat(poses[k]).cpu().numpy(),
                              torch.cat(points_on_hand[k]).cpu().numpy(), mk, keep(mk, config), rounds[k],
                              seconds * rounds[k] / tried))
    return out


# ------------------------------------------------------------------------------ dataset output

def quality(obj, hand: ShadowHand, pose: np.ndarray) -> dict:
    """Mean Q1 and diversity sigma (mean distance of corresponding hand vertices, m) of grasps."""
    from .energies import MeshSDF
    from .metrics import diversity, hand_object, q1_batch

    if len(pose) == 0:
        return {"q1_mean": None, "diversity": None}
    p = torch.as_tensor(pose, dtype=hand.dtype, device=hand.device)
    sdf = MeshSDF(obj.vertices, obj.faces, hand.device, name=obj.code)
    q1 = q1_batch([hand_object(hand, sdf, p, torch.full((len(p),), obj.scale, device=hand.device))])
    sigma = diversity(hand.mesh(p)[0])
    return {"q1_mean": float(q1.mean()), "diversity": None if math.isnan(sigma) else sigma}


@dataclass(frozen=True)
class SeedJob:
    """The seed search's per-object job for the object runner (:mod:`dhagrasp_warp.runner`)."""

    config: SeedConfig

    def setup(self, device) -> ShadowHand:
        return ShadowHand(device=device)

    def __call__(self, obj, hand: ShadowHand, device, progress: bool = False):
        """Seed grasps of one ``ObjectMesh`` -> (object, arrays, manifest entry)."""
        steps = self.config.steps * self.config.max_rounds
        with tqdm(total=steps, desc=obj.code, unit="step", leave=False, disable=not progress) as bar:
            result = synthesize(obj, self.config, hand, progress=bar.update)
        return self._output(obj, hand, result)

    def run_many(self, objects: list, hand: ShadowHand, device, progress: bool = False) -> list:
        """Several objects in one batch (:func:`synthesize_objects`): per object (object, arrays, entry) as
        ``__call__`` gives it, or the bad-input exception its check raised (the others go on)."""
        out, good = [None] * len(objects), []
        for k, obj in enumerate(objects):
            try:
                _check_object(obj, self.config)
                good.append(k)
            except BAD_INPUT as e:
                out[k] = e
        if good:
            steps = self.config.steps * self.config.max_rounds
            with tqdm(total=steps, desc=f"{len(good)} objects", unit="step", leave=False,
                      disable=not progress) as bar:
                results = synthesize_objects([objects[k] for k in good], self.config, hand, progress=bar.update)
            for k, result in zip(good, results):
                out[k] = self._output(objects[k], hand, result)
        return out

    def _output(self, obj, hand: ShadowHand, result: SeedResult):
        arrays = result.kept_arrays()
        k = result.kept
        entry = {"code": obj.code, "mesh": mesh_relpath(obj.code), "source": obj.source,
                 "category": obj.category, "scale": result.scale, "grasps": int(k.sum()),
                 "tried": len(k), "rounds": result.rounds, "seconds": result.seconds,
                 "max_pen_visual": float(result.measures["pen_visual"][k].max(initial=0.0)),
                 **quality(obj, hand, arrays["right_pose"])}
        return obj, arrays, entry


def seed_writer(out, config: SeedConfig, inputs: dict | None = None, input_paths=(), force: bool = False,
                retry_empty: bool = False) -> DatasetWriter:
    """The writer of a seed dataset folder (applies the output rule at once)."""
    return DatasetWriter(out, "single-hand", "seed", config=config.to_json(), inputs=inputs or {},
                         input_paths=input_paths, force=force, retry_empty=retry_empty, count_key="grasps")


def run_seeds(objects, out, config: SeedConfig = SeedConfig(), device="cpu", inputs: dict | None = None,
              progress: bool = True, *, input_paths=(), force: bool = False, retry_empty: bool = False,
              ray: bool = False, max_retries: int = 3, max_in_flight: int = 256) -> list[dict]:
    """Seed grasps of every ``ObjectMesh`` into the single-hand dataset folder ``out``
    (``objects/<code>.obj``, ``grasps/<code>.npz`` with right_pose, scale and the measures,
    ``grasps/<code>.json`` its manifest entry). Resumes: an object whose entry exists is skipped
    (one that kept nothing too, unless ``retry_empty``). ``ray``: one Ray task per unfinished object,
    or per group of ``config.batch_objects`` (after :func:`dhagrasp_warp.distributed.init_ray`); raises
    :class:`~dhagrasp_warp.distributed.TaskFailures` after writing the manifest if any failed.
    Returns the manifest's object entries."""
    check_config(config)
    objects = list(objects)
    codes = [o.code for o in objects]
    if len(set(codes)) != len(codes):
        raise ValueError(f"object codes must be unique, got {codes}")
    paths = [*input_paths, *(o.source for o in objects if isinstance(o.source, str) and Path(o.source).exists())]
    writer = seed_writer(out, config, inputs, paths, force, retry_empty)
    start = time.perf_counter()
    if config.batch_objects > 1:   # fixed groups: a group's grasps depend on its members (one random stream)
        result = run_groups(objects, SeedJob(config), writer, device, config.batch_objects, progress=progress,
                            postfix="grasps", fixed=True, ray=ray, max_retries=max_retries,
                            max_in_flight=max_in_flight)
    else:
        result = run_objects(objects, SeedJob(config), writer, device, progress=progress, ray=ray,
                             max_retries=max_retries, max_in_flight=max_in_flight)
    entries = writer.entries([c for c in codes if writer.entry_path(c).is_file()])
    totals = {"objects": len(entries), "grasps": sum(e["grasps"] for e in entries),
              "tried": sum(e["tried"] for e in entries), "seconds": sum(e["seconds"] for e in entries)}
    writer.finish(versions=versions(), device=f"{device} (Ray tasks)" if ray else str(device), totals=totals,
                  wall_time=time.perf_counter() - start, objects=entries)
    result.raise_failures()
    return entries


DEMO_SEEDS = "data/demo_seeds.npz"
PACKED = ("right_pose", "scale", "E_fc", "E_dis", "E_pen", "E_spen", "E_joints", "pen_visual")


def pack_seeds(folder, path, command: str = "") -> None:
    """Pack a seed dataset folder's grasps into one npz, keys ``<code>.<array>`` (float32), and
    write ``<path>.json``: the command that made it, settings, versions, machine, per-object counts."""
    import json
    import os
    import platform

    ds = Dataset(folder)
    arrays = {f"{code}.{k}": np.asarray(v, np.float32) for code in ds.codes
              for k, v in ds.grasps(code).items() if k in PACKED}
    atomic_write_npz(path, **arrays)
    m = ds.manifest
    keys = ("code", "category", "scale", "grasps", "tried", "rounds", "seconds", "q1_mean", "diversity",
            "max_pen_visual")
    info = {"format": "dhagrasp-warp-packed-seeds", "version": 1, "command": command,
            "machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                        "platform": platform.platform()},
            **{k: m[k] for k in ("config", "versions", "device", "totals", "wall_time")},
            "objects": [{k: o.get(k) for k in keys} for o in m["objects"]]}
    atomic_write_text(Path(path).with_suffix(".json"), json.dumps(info, indent=2))
    for written in (path, Path(path).with_suffix(".json")):
        os.chmod(written, 0o644)  # package data: readable by all whatever the umask


def load_demo_seeds(path=None) -> dict[str, dict[str, np.ndarray]]:
    """The shipped seed grasps of the demo set (``demo_objects()``): code -> {right_pose (N, 31),
    scale (N,), E_fc, E_dis, E_pen, E_spen, E_joints, pen_visual}. ``path``: another packed file."""
    from importlib import resources

    path = path or resources.files("dhagrasp_warp").joinpath(DEMO_SEEDS)
    arrays = read_npz(path)
    seeds: dict[str, dict[str, np.ndarray]] = {}
    for key, value in arrays.items():
        code, _, name = key.rpartition(".")
        if not code:
            raise DatasetError(f"{path}: key {key!r} is not '<code>.<array>'")
        seeds.setdefault(code, {})[name] = value
    for code, s in seeds.items():
        if "right_pose" not in s or "scale" not in s:
            raise DatasetError(f"{path}: object {code!r} lacks right_pose or scale")
        n = len(check_poses(s["right_pose"], f"{path} {code}.right_pose"))
        if s["scale"].ndim != 1 or n != len(s["scale"]):
            raise DatasetError(f"{path}: object {code!r} has {n} poses and scales of shape {s['scale'].shape}")
    return seeds


# ------------------------------------------------------------------------------------------ CLI

SEED_ZERO_OK = {"seed": int, "min_kept": "no minimum, one round", "switch_probability": "never switch",
                "cone": "no jitter", "joint_jitter": "no jitter"}
"""SeedConfig fields where 0 is meaningful (what it means, for --help); the other numbers are positive."""


def build_parser():
    from . import cli

    p = cli.ArgumentParser(prog="python -m dhagrasp_warp.seed", description=__doc__.split("\n")[0])
    p.add_argument("meshes", nargs="*", help="mesh files or DexGraspNet meshdata folders")
    p.add_argument("--demo", nargs="?", const="all", default=None,
                   help="the built-in demo set (demo_objects()), or a comma-separated list of demo codes "
                        "(demo-<category>-<variant>, any variant number)")
    p.add_argument("--demo-variants", type=int, metavar="N",
                   help="the demo codes demo-<category>-<000..N-1> of all nine categories (a DualHands-Sem-like set)")
    p.add_argument("--out", required=True, help="output dataset folder (resumed if it exists)")
    p.add_argument("--scale", type=cli.positive_float, default=None,
                   help="physical scale of every mesh (default: its own)")
    p.add_argument("--format", choices=("project", "dexgraspnet"), default="project",
                   help="dexgraspnet: also write OUT/dexgraspnet/<code>.npy (pickled qpos lists)")
    p.add_argument("--pack", default=None, help="also pack all grasps into this npz (+ .json settings)")
    cli.add_device(p)
    p.add_argument("--threads", type=cli.positive_int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--force", action="store_true",
                   help="redo an --out made with other settings (its finished objects are run again)")
    p.add_argument("--retry-empty", action="store_true",
                   help="run again the finished objects that kept no grasp (by default a rerun skips them)")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="one Ray task per object (a GPU each with --device cuda, else a CPU core), on this machine "
                        "or the cluster at ADDRESS; see docs/scale-out.md")
    for f in SeedConfig.__dataclass_fields__.values():
        if isinstance(f.default, bool) or not isinstance(f.default, (int, float, str)):
            continue
        flag, zero = "--" + f.name.replace("_", "-"), SEED_ZERO_OK.get(f.name)
        if isinstance(f.default, str):
            p.add_argument(flag, default=f.default, help=f"SeedConfig.{f.name} (default: %(default)s)")
        elif zero is int:
            p.add_argument(flag, type=int, default=f.default, help=f"SeedConfig.{f.name} (default: %(default)s)")
        else:
            kind = (cli.non_negative_int if isinstance(f.default, int) else cli.non_negative_float) if zero else \
                   (cli.positive_int if isinstance(f.default, int) else cli.positive_float)
            note = f"; 0: {zero}" if zero else ""
            p.add_argument(flag, type=kind, default=f.default,
                           help=f"SeedConfig.{f.name} (default: %(default)s{note})")
    return p


def _main(argv=None) -> int:
    import sys
    from pathlib import Path

    from . import cli
    from .objects import load_object

    args = build_parser().parse_args(argv)
    cli.start(args, args.device)
    cli.check_out_dir(args.out)
    if args.pack:
        cli.check_out_file(args.pack, "--pack")
    for m in args.meshes:
        cli.check_in_path(m, "mesh")
    if args.threads:
        torch.set_num_threads(args.threads)
    config = SeedConfig(**{k: getattr(args, k) for k in SeedConfig.__dataclass_fields__ if hasattr(args, k)})
    objects = [load_object(m, scale=args.scale) for m in args.meshes]
    if args.demo or args.demo_variants is not None:
        codes = demo_codes(args.demo_variants) if args.demo_variants is not None else []
        if args.demo:
            codes += demo_codes(3) if args.demo == "all" else args.demo.split(",")  # all: demo_objects()
        unknown = [c for c in codes if not is_demo_code(c)]
        if unknown:
            raise ValueError(f"--demo: unknown codes {unknown} (demo codes are demo-<category>-<variant>)")
        demos = [demo_object(c) for c in dict.fromkeys(codes)]
        if args.scale is not None:   # --scale is every mesh's, the demo objects' too (DexGraspNet's rescaled copies)
            demos = [dataclasses.replace(o, scale=args.scale) for o in demos]
        objects += demos
    if not objects:
        raise ValueError("no objects: give mesh paths or --demo")
    inputs = {"meshes": args.meshes, "demo": args.demo, "demo_variants": args.demo_variants, "scale": args.scale}
    seed_writer(args.out, config, inputs, args.meshes, args.force, args.retry_empty)   # the output rule first
    if args.ray:
        init_ray(args.ray)
    try:
        entries = run_seeds(objects, args.out, config, args.device, inputs, input_paths=args.meshes,
                            force=args.force, retry_empty=args.retry_empty, ray=bool(args.ray))
    except TaskFailures as e:
        print(f"python -m dhagrasp_warp.seed: error: {e}", file=sys.stderr)
        return 1
    if args.format == "dexgraspnet":
        export_dataset(args.out, Path(args.out) / "dexgraspnet", "dexgraspnet", force=True, inside_ok=True)
    if args.pack:
        command = "python -m dhagrasp_warp.seed " + " ".join(argv if argv is not None else sys.argv[1:])
        pack_seeds(args.out, args.pack, command)
    for e in entries:
        print(f"{e['code']}: {e['grasps']}/{e['tried']} kept, {e['seconds']:.1f} s")
    empty = [e["code"] for e in entries if e["grasps"] == 0]
    if empty:
        print(f"{len(empty)} objects kept 0 ({', '.join(empty)}); rerun with --retry-empty to try them again")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.seed``; bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from . import cli

    return cli.command("python -m dhagrasp_warp.seed")(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())

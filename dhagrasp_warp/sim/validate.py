"""Grasp-holding validation of a dataset in Newton: six gravity directions x a friction sweep.

The library behind ``python -m dhagrasp_warp.validate DATASET`` (its CLI: :mod:`dhagrasp_warp.validate`).
Every (grasp, friction, direction) trial is one world of a batched Newton model (by default, ``pack="groups"``,
one model per (object, scale) group that fills half of ``max_worlds`` worlds, the smaller groups packed together;
``pack="objects"``: any objects and scales in one model; ``pack="object"``: one per object and scale).
Verdicts per trial: the anchors' rule (some hand-object contact remains at the end) and ours (the
object moved less than 2 cm and turned less than 15 degrees). A grasp succeeds at a friction when
all six directions pass. See docs/validation.md.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..store.atomic import atomic_save_npz, atomic_write_text
from ..store.errors import DatasetError
from ..store.reader import Dataset
from .backends import get_backend
from ..pose import JOINTS, POSE_DIM
from ..rotation import xyzw_to_wxyz
from .pack import DEFAULT_PACK, concatenate, effective_pack, large_group, plan_batches
from .scene import DIRECTION_NAMES, DIRECTIONS, SimSettings, TrialBatch, object_geometry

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
    right_squeeze: np.ndarray | None = None  # (N, 31) stored squeeze poses: the drive targets
    left_squeeze: np.ndarray | None = None
    grasp_index: np.ndarray | None = None  # (N,) row of each grasp in its file (default 0..N-1)

    def rows(self, index) -> "GraspSet":
        """The grasps at positions ``index`` (a slice or integer array)."""
        cut = lambda a: None if a is None else a[index]  # noqa: E731
        return replace(self, right_pose=self.right_pose[index], left_pose=cut(self.left_pose),
                       scale=self.scale[index], right_squeeze=cut(self.right_squeeze),
                       left_squeeze=cut(self.left_squeeze), grasp_index=self.file_rows()[index])

    def file_rows(self) -> np.ndarray:
        return np.arange(len(self.right_pose)) if self.grasp_index is None else np.asarray(self.grasp_index)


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
    build_time: float = 0.0  # seconds of wall_time spent building models and solvers (and capturing graphs)
    peak_device_bytes: int = 0  # most device memory in use at the end of one batch (CUDA; 0 on the CPU)
    overflow: np.ndarray | None = None  # (N, F, 6) bool: the solver ran out of contact / constraint room

    @property
    def overflow_count(self) -> int:
        """Trials whose solver dropped contacts or constraint rows (SimSettings.nconmax / njmax too small)."""
        return 0 if self.overflow is None else int(np.count_nonzero(self.overflow))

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
                             g.get("left_pose"), g["scale"], g.get("right_squeeze"), g.get("left_squeeze")))
    if sum(len(s.right_pose) for s in sets) == 0:
        raise DatasetError(f"{folder}: the dataset holds no grasps")
    return sets


def trial_batch(right: np.ndarray, left: np.ndarray | None, frictions, right_target: np.ndarray | None = None,
                left_target: np.ndarray | None = None) -> TrialBatch:
    """Worlds in grasp-major order: grasp, then friction, then the six directions. ``*_target``
    (N, 22) are the drive targets (default: the poses' own joints)."""
    n, f = len(right), len(frictions)
    rep = 6 * f
    each = lambda a: None if a is None else np.repeat(a, rep, axis=0)  # noqa: E731
    return TrialBatch(
        each(right), each(left), np.tile(DIRECTIONS, (n * f, 1)),
        np.tile(np.repeat(np.asarray(frictions, np.float64), 6), n), each(right_target), each(left_target),
    )


def outcomes(poses: np.ndarray, com: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre-of-mass displacement and rotation angle (degrees) of final poses that started at identity."""
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat(poses[:, 3:7])
    moved = np.linalg.norm(poses[:, :3] + rot.apply(com) - com, axis=1)
    return moved, np.degrees(rot.magnitude())


def simulate(geometry, trials: TrialBatch, settings: SimSettings, device=None, backend: str = "newton"):
    """(W, 7) final object poses and (W,) contact flags from the backend called ``backend``."""
    out = get_backend(backend).simulate(geometry, trials, settings, device)
    return out.poses, out.contact


def drive_targets(gs: GraspSet, settings: SimSettings):
    """Start poses and drive targets (N, 22) of a grasp set under ``settings``: the computed squeeze
    (``settings.squeeze`` > 0: start = target = squeezed), else the stored squeeze poses where the
    dataset has them and ``settings.stored_squeeze`` (start = grasp, target = squeeze), else the grasp."""
    right, left = np.asarray(gs.right_pose, np.float64), gs.left_pose
    left = None if left is None else np.asarray(left, np.float64)
    if settings.stored_squeeze and settings.squeeze == 0 and gs.right_squeeze is not None:
        rs = np.asarray(gs.right_squeeze, np.float64)
        ls = None if gs.left_squeeze is None else np.asarray(gs.left_squeeze, np.float64)
        if rs.shape != right.shape or (left is not None and (ls is None or ls.shape != left.shape)):
            raise ValueError(f"{gs.code}: right_squeeze / left_squeeze must match the poses' shape {right.shape}")
        return right, left, rs[:, JOINTS], None if left is None else ls[:, JOINTS]
    return right, left, None, None


class PartStore:
    """Finished batches of a validation run, one atomic npz each under ``folder``, with the settings
    they were made with (``settings.json``); a store opened with other settings is refused unless
    ``force`` (which empties it)."""

    def __init__(self, folder, key: dict, force: bool = False):
        self.folder = Path(folder)
        self.key = json.loads(json.dumps(key, sort_keys=True))
        stamp = self.folder / "settings.json"
        if stamp.is_file():
            try:
                old = json.loads(stamp.read_text())
            except (OSError, ValueError) as e:
                raise ValueError(f"{stamp}: unreadable ({e}); rerun with --force to start over") from e
            if old != self.key:
                if not force:
                    flat = lambda d: {f"{k}.{j}" if isinstance(v, dict) else k: (w if isinstance(v, dict) else v)  # noqa: E731
                                      for k, v in d.items() for j, w in (v.items() if isinstance(v, dict) else [(k, v)])}
                    a, b = flat(old), flat(self.key)
                    changed = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
                    raise ValueError(f"{self.folder}: finished batches were made with other settings "
                                     f"({', '.join(changed)} differ); rerun with --force to start over")
                shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        if not stamp.is_file():
            atomic_write_text(stamp, json.dumps(self.key, indent=2, sort_keys=True))

    def path(self, code: str, rows: np.ndarray) -> Path:
        return self.part_path(f"{code}.{int(rows[0])}-{len(rows)}")

    def part_path(self, name: str) -> Path:
        return self.folder / f"{name}.npz"

    def load(self, code: str, rows: np.ndarray) -> dict | None:
        return self.load_part(f"{code}.{int(rows[0])}-{len(rows)}", rows)

    def load_part(self, name: str, rows: np.ndarray, codes=None) -> dict | None:
        """The finished batch ``name`` if it holds the grasps ``rows`` (file rows) of objects ``codes``
        (one per grasp; not checked where None or where the part predates packing); else None."""
        path = self.part_path(name)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                part = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:  # a torn file cannot exist (atomic writes), but a bad disk can
            raise ValueError(f"{path}: unreadable finished batch ({e}); delete it to redo that batch") from e
        if not np.array_equal(part["grasp_index"], rows):
            return None
        if codes is not None and "codes" in part and not np.array_equal(part["codes"], np.asarray(codes)):
            return None
        return part

    def save(self, code: str, rows: np.ndarray, part: dict) -> None:
        self.save_part(f"{code}.{int(rows[0])}-{len(rows)}", part)

    def save_part(self, name: str, part: dict) -> None:
        atomic_save_npz(self.part_path(name), **part)


def filled_worlds(worlds: int, per_grasp: int, full: int) -> int:
    """The world count a batch of ``worlds`` trials (``per_grasp`` a grasp) is filled up to in a run
    whose full batches hold ``full`` (0: no filling): its grasps rounded up to a power of two, at most
    ``full``. Filling every short batch to ``full`` kept one world count, but a run of many small
    per-scale batches (objects of more than 12 hulls) then simulated 2.6x the trials it needed
    (the DexGraspNet sample's Table II on an H200, 2026-12-17), to save compiles of about 0.5 s."""
    if full <= worlds:
        return worlds
    grasps = -(-worlds // per_grasp)
    return max(worlds, min(full, per_grasp * (1 << (grasps - 1).bit_length())))


def batch_worlds(batches: list, per_grasp: int, max_worlds: int, pack: str, fill: bool) -> list[int]:
    """The world count each batch of a plan (:func:`~.pack.plan_batches`) simulates: its trials, filled up
    (``fill``, in a packed run of several batches) with copies of its last world to :func:`filled_worlds`. With
    ``pack="groups"`` that fill is for the packed batches of the small groups; a large group's chunks, which differ
    by at most one grasp, are filled to its largest, so that they share one layout and a scene
    (``NewtonBackend(reuse=True)``), rather than to a power of two grasps (one of 0.6 of a model would simulate
    1.7x its trials)."""
    full = max_worlds // per_grasp * per_grasp if fill and pack != "object" and len(batches) > 1 else 0
    worlds = [sum(len(seg.positions) for seg in b) * per_grasp for b in batches]
    if pack != "groups":
        return [filled_worlds(w, per_grasp, full) for w in worlds]
    trials = {}   # (set, scale) -> the group's trials: a large group's (plan_batches) are chunked on their own
    for seg in (seg for b in batches for seg in b):
        key = (seg.set_index, seg.scale)
        trials[key] = trials.get(key, 0) + len(seg.positions) * per_grasp
    group = [(b[0].set_index, b[0].scale) if large_group(trials[(b[0].set_index, b[0].scale)], max_worlds) else None
             for b in batches]   # a large group's chunk, or None: a packed batch
    largest = {}
    for g, w in zip(group, worlds):
        largest[g] = max(largest.get(g, 0), w)
    return [filled_worlds(w, per_grasp, full) if g is None else largest[g] if fill else w
            for g, w in zip(group, worlds)]


def default_fill(pack: str, device) -> bool:
    """``validate_sets``' default ``fill``: a packed run on CUDA."""
    return pack != "object" and _is_cuda(device)


def validate_sets(sets: list[GraspSet], frictions=PAPER_FRICTIONS, settings: SimSettings | None = None,
                  device=None, max_worlds: int = 4096, backend: str = "newton", progress=None,
                  parts: PartStore | None = None, record: int = 0, motion_dir=None,
                  pack: str = DEFAULT_PACK, fill: bool | None = None, overlap: bool = True) -> ValidationResult:
    """Run every grasp x friction x direction trial of ``sets``; ``progress(n)`` is called per batch.

    ``pack``: "objects" fills each batched model with up to ``max_worlds`` trials of any
    objects and scales (:func:`plan_batches`); "object" builds one model per object and scale (the
    only way for a backend that simulates one object at a time, e.g. MuJoCo C, which always takes
    it); "groups" (default, ``DEFAULT_PACK``) one model per object and scale for the groups of at least half a
    model, packing the rest. ``fill``: in a packed run of several batches, a batch with fewer worlds than the
    others is filled up with copies of its last world (their results dropped) to a power-of-two number of
    grasps (:func:`filled_worlds`), so the models of a run have a few world counts:
    mujoco_warp specialises kernels on the per-world arrays' sizes, and each new world count
    compiles anew (default: on CUDA). ``overlap``: each batch is prepared (model, solver, CUDA graph)
    before the last one's result is read, so on CUDA the host builds it while the GPU simulates the
    last (:meth:`~.backends.Backend.prepare`; the same results); a batch of the same layout as a finished one
    (e.g. the next grasps of one object) reuses its scene (``NewtonBackend(reuse=...)``; ``backend`` may be a
    backend object as well as a name). ``parts``: finished
    batches are saved there and found again on a rerun (resume). ``record``: the object's motion
    of the first ``record`` trials (dataset order) is written to ``motion_dir``."""
    settings = settings or SimSettings()
    engine = get_backend(backend)
    pack = effective_pack(pack, backend)
    if fill is None:
        fill = default_fill(pack, device)
    frictions = np.asarray(frictions, np.float64)
    if frictions.ndim != 1 or len(frictions) == 0 or (frictions < 0).any() or not np.isfinite(frictions).all():
        raise ValueError(f"frictions must be a non-empty list of finite values >= 0, got {frictions}")
    per_grasp = 6 * len(frictions)
    if max_worlds < per_grasp:
        raise ValueError(f"max_worlds={max_worlds} cannot hold one grasp's {per_grasp} trials")
    if record < 0:
        raise ValueError(f"record must be >= 0 trials, got {record}")
    poses = []
    for gs in sets:
        right, left, right_target, left_target = drive_targets(gs, settings)
        if right.ndim != 2 or right.shape[1] != POSE_DIM or (left is not None and left.shape != right.shape):
            raise ValueError(f"{gs.code}: poses must be (N, {POSE_DIM}) arrays of equal shape")
        poses.append((right, left, right_target, left_target))
    geometries = {}  # (set, scale) -> ObjectGeometry, dropped once its group is done
    batches = plan_batches(sets, per_grasp, max_worlds, pack)
    targets = batch_worlds(batches, per_grasp, max_worlds, pack, fill)
    plan, grasp0 = [], 0   # per batch: its grasps, their objects and file rows, recorded worlds, part name
    for batch in batches:
        count = sum(len(seg.positions) for seg in batch)
        batch_codes = np.array([sets[seg.set_index].code for seg in batch for _ in seg.positions])
        rows = np.concatenate([sets[seg.set_index].file_rows()[seg.positions] for seg in batch])
        want = [w for w in range(count * per_grasp) if grasp0 * per_grasp + w < record]
        name = (f"{batch_codes[0]}.{int(rows[0])}-{len(rows)}" if pack == "object"
                else f"batch-{grasp0:08d}-{count}")
        plan.append((count, batch_codes, rows, want, name))
        grasp0 += count
    done, peak = [], 0   # finished parts in batch order
    clock = time.perf_counter()   # when the last result was read: a batch's seconds run from there (or its start)
    pending = None   # (plan index, prepared batch, worlds, objects, trials, start): launched, result not read

    def finish(k: int, out, worlds: int, objects, trials, start: float) -> dict:
        nonlocal clock, peak
        count, batch_codes, rows, _, name = plan[k]
        out.poses, out.contact = out.poses[:worlds], out.contact[:worlds]
        d, a = outcomes(out.poses, np.stack([g.com for g in objects])[trials.object_index[:worlds]])
        shape = (count, len(frictions), 6)
        now = time.perf_counter()
        part = {"grasp_index": rows, "codes": batch_codes, "displacement": d.reshape(shape),
                "rotation_deg": a.reshape(shape), "contact": out.contact.reshape(shape),
                "overflow": (np.zeros(worlds, bool) if out.overflow is None else out.overflow[:worlds]).reshape(shape),
                "seconds": np.array(now - max(clock, start)),
                "build_seconds": np.array(out.stats.get("build_seconds", 0.0))}
        clock = now
        peak = max(peak, int(out.stats.get("device_bytes", 0)))
        if out.motion:
            for seg in batches[k]:
                n = len(seg.positions) * per_grasp
                mine = {w - seg.first_world: m for w, m in out.motion.items() if 0 <= w - seg.first_world < n}
                if mine:
                    gs = sets[seg.set_index]
                    write_motion(motion_dir, gs.code, gs.file_rows()[seg.positions], frictions, mine, settings)
        if parts is not None:
            parts.save_part(name, part)
        return part

    def settle() -> None:   # read the launched batch's result
        nonlocal pending
        if pending is not None:
            k, job, *rest = pending
            pending = None
            done.append(finish(k, job.result(), *rest))
            if progress is not None:
                progress(plan[k][0])

    try:
        for k, (batch, target) in enumerate(zip(batches, targets)):
            count, batch_codes, rows, want, name = plan[k]
            part = None if parts is None or want else parts.load_part(name, rows, batch_codes)
            if part is not None:
                settle()
                done.append(part)
                if progress is not None:
                    progress(count)
                continue
            start = time.perf_counter()
            objects, trials = batch_trials(batch, sets, poses, geometries, frictions, settings)
            worlds = trials.world_count
            if worlds < target:
                trials = trials.take(np.minimum(np.arange(target), worlds - 1))
            geometry = objects[0] if len(objects) == 1 else objects
            live = {(seg.set_index, seg.scale) for seg in batch[-1:]}
            geometries = {key: g for key, g in geometries.items() if key in live}
            if want:   # recorded motion: stepped eagerly, alone
                settle()
                done.append(finish(k, engine.simulate(geometry, trials, settings, device, record=want), worlds, objects,
                                   trials, start))
                if progress is not None:
                    progress(count)
                continue
            if not overlap:
                settle()
            job = engine.prepare(geometry, trials, settings, device)   # while the last batch still simulates
            settle()
            job.launch()
            pending = (k, job, worlds, objects, trials, start)
        settle()
    finally:
        engine.clear()   # the scenes kept for reuse (GPU memory) go with the run, or with its error
    if not done:
        raise ValueError("nothing to validate: no grasps")
    codes = [c for count, batch_codes, *_ in plan for c in batch_codes]
    cat = lambda key: np.concatenate([p[key] for p in done])  # noqa: E731
    overflow = np.concatenate([part_overflow(p) for p in done])
    seconds = sum(float(p["seconds"]) for p in done)   # seconds of the batches, resumed ones too
    build = sum(float(p.get("build_seconds", 0.0)) for p in done)
    return ValidationResult(codes, cat("grasp_index"), frictions, cat("displacement"), cat("rotation_deg"),
                            cat("contact"), settings, seconds, engine.device_name(device), build, peak, overflow)


def part_overflow(part: dict) -> np.ndarray:
    """A finished batch's per-trial overflow flags (all False for parts saved before they were kept)."""
    return part["overflow"] if "overflow" in part else np.zeros(part["contact"].shape, bool)


def batch_trials(batch, sets, poses, geometries: dict, frictions, settings: SimSettings):
    """The objects of a batch (one per segment; ``geometries`` caches them by (set, scale)) and its
    trials, segment after segment, each world's object in ``object_index``."""
    objects, pieces = [], []
    for seg in batch:
        gs, key = sets[seg.set_index], (seg.set_index, seg.scale)
        if key not in geometries:
            geometries[key] = object_geometry(gs.vertices * seg.scale, gs.faces, settings.density, name=gs.code)
        geometry = geometries[key]
        right, left, right_target, left_target = poses[seg.set_index]
        cut = lambda a: None if a is None else a[seg.positions]  # noqa: E731
        r, l = right[seg.positions], cut(left)
        if settings.squeeze > 0:
            from .squeeze import squeeze_poses

            r, l = squeeze_poses(geometry, r, l, settings.squeeze, settings=settings)
        objects.append(geometry)
        pieces.append(trial_batch(r, l, frictions, cut(right_target), cut(left_target)))
    trials = concatenate(pieces)
    trials.object_index = np.repeat(np.arange(len(batch)), [p.world_count for p in pieces])
    return objects, trials


def _is_cuda(device) -> bool:
    import warp as wp

    return wp.get_device(device).is_cuda


def write_motion(folder, code: str, rows: np.ndarray, frictions, motion: dict, settings: SimSettings) -> list[Path]:
    """One npz per recorded world of a batch (grasp-major order: grasp, friction, direction) as
    ``<code>-<grasp>-<friction>-<direction>.npz``: object_positions (T, 3) and object_quats (T, 4, wxyz)
    of the object's body frame in its start frame, fps, gravity (3,) m/s^2."""
    if folder is None:
        raise ValueError("recording motion needs a folder")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for w, T in sorted(motion.items()):
        g, rest = divmod(w, 6 * len(frictions))
        f, k = divmod(rest, 6)
        path = folder / f"{code}-{int(rows[g])}-{frictions[f]:g}-{DIRECTION_NAMES[k]}.npz"
        atomic_save_npz(path, object_positions=T[:, :3], object_quats=xyzw_to_wxyz(T[:, 3:7]),
                        fps=np.array(1.0 / settings.frame_dt), gravity=DIRECTIONS[k] * settings.gravity)
        written.append(path)
    return written


def run_key(frictions, settings: SimSettings, backend: str, max_worlds: int, limit, what: str,
            pack: str = DEFAULT_PACK) -> dict:
    """Everything that changes a validation run's finished batches (the resume check). ``contacts`` names the
    pairs that may touch: batches of Newton runs before 2026-12-24 let the two hands collide (no such key)."""
    return {"frictions": [float(f) for f in frictions], "settings": asdict(settings), "backend": backend,
            "max_worlds": int(max_worlds), "limit": limit, "grasps": what, "pack": effective_pack(pack, backend),
            "contacts": "hand-object"}


def _source_folder(origin: str, folder: Path) -> Path | None:
    """The source dataset a manifest names: the path as recorded (absolute, or relative to where this runs),
    else, for a relative path, the same path beside the dataset folder (recorded relative to the folder
    SymOpt ran in, which held both); None when neither is a dataset folder."""
    if not origin:
        return None
    places = [Path(origin)] if Path(origin).is_absolute() else [Path(origin), Path(folder).resolve().parent / origin]
    return next((path for path in places if (path / "manifest.json").is_file()), None)


def source_sets(folder) -> list[GraspSet]:
    """The single-hand baseline of a dataset: for a dual-hand (SymOpt) dataset the right-hand source
    grasps its pairs came from (the distinct ``right_source`` rows of the sources its manifest names:
    the built-in demo set or a dataset folder in the project's format), for a single-hand dataset its
    own ``right_pose``; grasp_index = the row in the source file."""
    ds = Dataset(folder)
    out = []
    for gs in read_dataset(folder):
        g = ds.grasps(gs.code)
        if gs.left_pose is None:
            out.append(replace(gs, right_squeeze=None, left_squeeze=None))
            continue
        if "right_source" not in g:
            raise DatasetError(f"{ds.folder}/grasps/{gs.code}.npz: dual-hand grasps without right_source")
        origin = str(ds.objects[gs.code].get("source", ""))
        if origin == "built-in demo set":
            from ..seed import load_demo_seeds

            src = load_demo_seeds()[gs.code]
        elif (found := _source_folder(origin, ds.folder)) is not None:
            src = Dataset(found).grasps(gs.code)
        else:
            raise DatasetError(f"{ds.folder}/manifest.json: the sources of {gs.code} ({origin!r}) are neither the "
                               f"demo set nor a dataset folder (as given, or beside {ds.folder}); convert them "
                               "(dataset import) and validate those")
        rows = np.unique(np.asarray(g["right_source"], np.int64))
        if len(rows) and (rows.min() < 0 or rows.max() >= len(src["right_pose"])):
            raise DatasetError(f"{ds.folder}/grasps/{gs.code}.npz: right_source outside the {len(src['right_pose'])} "
                               f"source grasps of {origin}")
        out.append(GraspSet(gs.code, gs.vertices, gs.faces, np.asarray(src["right_pose"])[rows], None,
                            np.asarray(src["scale"])[rows], grasp_index=rows))
    return out


def stored_values(folder, key: str) -> dict[str, np.ndarray] | None:
    """Each object's per-grasp field ``key`` of a dataset (e.g. SymOpt's ``mu_balance``) as {code: (N,)},
    or None where some object's grasp file lacks it; a field whose length is not the file's number of
    grasps is a :class:`DatasetError` (call it before a long run: the check is cheap)."""
    ds, out = Dataset(folder), {}
    for code in ds.codes:
        g = ds.grasps(code)
        if key not in g:
            return None
        values = np.asarray(g[key], np.float64).reshape(-1)
        if len(values) != len(g["right_pose"]):
            raise DatasetError(f"{ds.folder}/grasps/{code}.npz: {key} holds {len(values)} values for "
                               f"{len(g['right_pose'])} grasps")
        out[code] = values
    return out


def values_of(result: ValidationResult, stored: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) the :func:`stored_values` of each grasp of ``result`` (its codes and grasp rows, dataset order)."""
    return np.array([stored[code][int(row)] for code, row in zip(result.codes, result.grasp_index)], np.float64)


def validate_dataset(folder, frictions=PAPER_FRICTIONS, settings: SimSettings | None = None, device=None,
                     max_worlds: int = 4096, limit: int | None = None, backend: str = "newton",
                     progress=None, parts: PartStore | None = None, record: int = 0, motion_dir=None,
                     sources: bool = False, pack: str = DEFAULT_PACK) -> ValidationResult:
    """Validate the grasps of a dataset folder (at most ``limit`` grasps per object); ``sources``:
    its single-hand baseline instead (:func:`source_sets`)."""
    sets = source_sets(folder) if sources else read_dataset(folder)
    if limit is not None:
        sets = [s.rows(slice(None, limit)) for s in sets]
    return validate_sets(sets, frictions, settings, device, max_worlds, backend, progress, parts, record, motion_dir,
                         pack)


if __name__ == "__main__":  # the old spelling of the command runs the command (dhagrasp_warp.validate)
    import runpy

    runpy.run_module("dhagrasp_warp.validate", run_name="__main__", alter_sys=True)

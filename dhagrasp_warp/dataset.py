"""Grasp datasets on disk: the project's safe format, and the anchors' pickled .npy formats.

Layout of a dataset folder (format ``dhagrasp-warp-dataset``, version 1)::

    manifest.json          format, version, inputs, config, versions, totals, per-object entries
    objects/<code>.obj     normalised mesh; grasps live in the frame of this mesh times ``scale``
    grasps/<code>.npz      no pickles: ``right_pose`` (N, 31), optional ``left_pose`` (N, 31),
                           ``scale`` (N,), plus per-grasp extras (energies, steps, sources)

A pose is ``[t(3), rot6d(6), 22 joints in DexGraspNet order]``: the palm frame in the object
frame. A single-hand dataset (the seeds SymOpt starts from) has ``right_pose`` only.
Every file is written atomically (temporary file + rename), so a killed run never leaves a
truncated file and a rerun can trust whatever it finds.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

FORMAT = "dhagrasp-warp-dataset"
VERSION = 1
POSE_DIM = 31


class DatasetError(ValueError):
    """A dataset file is missing, malformed or holds invalid values."""


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_save_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Write ``arrays`` to ``path`` (.npz, uncompressed) atomically."""
    _atomic_write(Path(path), lambda f: np.savez(f, **arrays))


def atomic_write_text(path: str | Path, text: str) -> None:
    _atomic_write(Path(path), lambda f: f.write(text.encode()))


def write_manifest(folder: str | Path, manifest: dict) -> None:
    manifest = {"format": FORMAT, "version": VERSION, **manifest}
    atomic_write_text(Path(folder) / "manifest.json", json.dumps(manifest, indent=2, default=_json_default))


def _json_default(x):
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


RUN_PACKAGES = ("dhagrasp-warp", "warp-lang", "torch", "numpy", "trimesh")


def versions(packages: tuple[str, ...] = RUN_PACKAGES) -> dict[str, str]:
    """Installed versions of ``packages`` (distribution names) and Python, for a run's manifest."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "missing"
    return out


def check_poses(poses: np.ndarray, what: str) -> np.ndarray:
    """Validate a (N, 31) pose array; ``what`` names its origin in the error."""
    poses = np.asarray(poses)
    if poses.ndim != 2 or poses.shape[1] != POSE_DIM:
        raise DatasetError(f"{what}: expected poses of shape (N, {POSE_DIM}), got {poses.shape}")
    bad = ~np.isfinite(poses).all(axis=1)
    if bad.any():
        raise DatasetError(f"{what}: {int(bad.sum())} pose(s) contain NaN or inf (first at row {int(np.argmax(bad))})")
    return poses


class Dataset:
    """A dataset folder opened for reading (manifest, meshes, grasps)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        path = self.folder / "manifest.json"
        if not path.is_file():
            raise DatasetError(f"{self.folder}: not a dataset folder (no manifest.json)")
        try:
            self.manifest = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{path}: unreadable manifest ({e})") from e
        if self.manifest.get("format") != FORMAT:
            raise DatasetError(f"{path}: format is {self.manifest.get('format')!r}, expected {FORMAT!r}")
        if self.manifest.get("version") != VERSION:
            raise DatasetError(f"{path}: version {self.manifest.get('version')!r} is not supported (expected {VERSION})")
        self.objects = {o["code"]: o for o in self.manifest.get("objects", [])}

    @property
    def codes(self) -> list[str]:
        return list(self.objects)

    def mesh_path(self, code: str) -> Path:
        entry = self._entry(code)
        path = self.folder / entry.get("mesh", f"objects/{code}.obj")
        if not path.is_file():
            raise DatasetError(f"{self.folder}: mesh of object {code!r} is missing ({path})")
        return path

    def load_object(self, code: str):
        from .objects import load_object

        return load_object(self.mesh_path(code))

    def grasps(self, code: str, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """The arrays of ``grasps/<code>.npz``, poses validated; ``keys`` must be there too."""
        self._entry(code)
        return load_grasps(self.folder / "grasps" / f"{code}.npz", keys)

    def _entry(self, code: str) -> dict:
        if code not in self.objects:
            raise DatasetError(f"{self.folder}: no object {code!r} in the manifest")
        return self.objects[code]


def read_npz(path: str | Path, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """All arrays of an .npz file (no pickles); a missing file, a bad file or a missing key is named."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file is missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError) as e:
        raise DatasetError(f"{path}: unreadable ({e})") from e
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise DatasetError(f"{path}: missing key(s) {missing}")
    return arrays


def load_grasps(path: str | Path, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read one object's grasp file (no pickles), with ``keys`` besides the poses, and validate its
    poses and scales."""
    path = Path(path)
    arrays = read_npz(path, ("right_pose", *keys))
    n = len(check_poses(arrays["right_pose"], f"{path} right_pose"))
    if "left_pose" in arrays and len(check_poses(arrays["left_pose"], f"{path} left_pose")) != n:
        raise DatasetError(f"{path}: left_pose and right_pose have different lengths")
    scale = arrays.get("scale")
    if scale is None or scale.shape != (n,) or not (np.isfinite(scale) & (scale > 0)).all():
        raise DatasetError(f"{path}: 'scale' must be {n} positive finite values")
    return arrays


PROG = "python -m dhagrasp_warp.dataset"


def build_parser():
    from . import cli

    p = cli.ArgumentParser(prog=PROG,
                           description="Convert grasp datasets between this project's folder format and the "
                                       "anchors' pickled .npy lists (DexGraspNet: right hands; BimanGrasp: both "
                                       "hands, left hand converted to BimanGrasp's convention, see docs/symopt.md).")
    sub = p.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="write <out>/<code>.npy for every object of a dataset folder")
    ex.add_argument("dataset", help="dataset folder (manifest.json)")
    ex.add_argument("--format", required=True, choices=("dexgraspnet", "bimangrasp"), help="the anchors' format")
    ex.add_argument("--out", required=True, help="folder for the .npy files")
    im = sub.add_parser("import", help="read a folder of <code>.npy files and their meshes into a dataset folder")
    im.add_argument("grasps", help="folder of <code>.npy files")
    im.add_argument("--meshes", required=True, help="meshdata layout (<code>/coacd/decomposed.obj) or flat mesh folder")
    im.add_argument("--format", required=True, choices=("dexgraspnet", "bimangrasp"), help="the anchors' format")
    im.add_argument("--out", required=True, help="dataset folder to write")
    im.add_argument("--trust-pickle", action="store_true", help="allow reading pickles (they can run code)")
    cli.add_any_size(im)
    return p


def _check_import_sizes(args) -> None:
    """Before an import writes anything: every object at its grasps' scales within the hands' size
    range (objects.check_object_size), unless --any-size."""
    import torch

    from . import interop
    from .hand import ShadowHand
    from .objects import check_object_size, load_object
    from .symopt.run import find_mesh

    right = ShadowHand("right", dtype=torch.float64)
    left = ShadowHand("left", dtype=torch.float64) if args.format == "bimangrasp" else None
    for path in sorted(Path(args.grasps).glob("*.npy")):
        if left is None:
            scale = interop.read_dexgraspnet(path, right, args.trust_pickle)[-1]
        else:
            scale = interop.read_bimangrasp(path, right, left, args.trust_pickle)[-1]
        check_object_size(load_object(find_mesh(args.meshes, path.stem)), scale)


def _main(argv=None) -> int:
    from . import cli, interop

    args = build_parser().parse_args(argv)
    cli.start(args)
    if args.command == "export":
        cli.check_dataset(args.dataset)
        cli.check_out_dir(args.out)
        files = interop.export_dataset(args.dataset, args.out, args.format)
        print(f"wrote {len(files)} {args.format} files to {args.out}")
    else:
        cli.check_in_path(args.grasps, "GRASPS", "dir")
        cli.check_in_path(args.meshes, "--meshes", "dir")
        cli.check_out_dir(args.out)
        if not args.any_size:
            _check_import_sizes(args)
        codes = interop.import_files(args.grasps, args.meshes, args.out, args.format, args.trust_pickle)
        print(f"imported {len(codes)} objects into {args.out}")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.dataset export|import``: convert to and from the anchors' .npy formats;
    bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from . import cli

    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())

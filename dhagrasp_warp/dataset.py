"""Grasp datasets on disk: the public names of :mod:`dhagrasp_warp.store`, and the conversion CLI.

Layout of a dataset folder (format ``dhagrasp-warp-dataset``, version 1)::

    manifest.json          format, version, inputs, config, versions, totals, per-object entries
    objects/<code>.obj     normalised mesh; grasps live in the frame of this mesh times ``scale``
    grasps/<code>.npz      no pickles: ``right_pose`` (N, 31), optional ``left_pose`` (N, 31),
                           ``scale`` (N,), plus per-grasp extras (energies, steps, sources)
    grasps/<code>.json     the object's entry (written last: the object is finished)

A pose is ``[t(3), rot6d(6), 22 joints in DexGraspNet order]``: the palm frame in the object
frame. A single-hand dataset (the seeds SymOpt starts from) has ``right_pose`` only.
Every file is written atomically (temporary file + rename), so a killed run never leaves a
truncated file and a rerun can trust whatever it finds.

``python -m dhagrasp_warp.dataset export|import`` converts to and from the anchors' .npy formats;
``merge`` joins dataset folders of one kind (different objects) into one.
"""

from __future__ import annotations

from pathlib import Path

from .store.atomic import atomic_save_npz, atomic_write, atomic_write_bytes, atomic_write_npz, atomic_write_text
from .store.errors import DatasetError
from .store.layout import FORMAT, POSE_DIM, RUN_PACKAGES, VERSION, entry_path, versions
from .store.reader import Dataset, check_poses, load_grasps, read_npz
from .store.writer import DatasetWriter, check_checkpoint, refuse_own_input, write_manifest

__all__ = ["FORMAT", "VERSION", "POSE_DIM", "RUN_PACKAGES", "DatasetError", "Dataset", "DatasetWriter",
           "atomic_save_npz", "atomic_write", "atomic_write_bytes", "atomic_write_npz", "atomic_write_text",
           "check_checkpoint", "check_poses", "entry_path", "load_grasps", "read_npz", "refuse_own_input",
           "versions", "write_manifest", "main"]


STORE_FORMATS = ("dexgraspbench", "parquet")


PROG = "python -m dhagrasp_warp.dataset"


def build_parser():
    from . import cli

    p = cli.ArgumentParser(prog=PROG,
                           description="Convert grasp datasets between this project's folder format and the "
                                       "anchors' pickled .npy lists (DexGraspNet: right hands; BimanGrasp: both "
                                       "hands, left hand converted to BimanGrasp's convention, see docs/symopt.md), "
                                       "or merge dataset folders of one kind.")
    sub = p.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="write <out>/<code>.npy for every object of a dataset folder")
    ex.add_argument("dataset", help="dataset folder (manifest.json)")
    ex.add_argument("--format", required=True, choices=("dexgraspnet", "bimangrasp", *STORE_FORMATS),
                    help="the anchors' .npy formats, DexGraspBench's per-grasp files, or Parquet shards")
    ex.add_argument("--out", required=True, help="folder for the .npy files")
    ex.add_argument("--force", action="store_true", help="overwrite .npy files already in --out")
    im = sub.add_parser("import", help="read a folder of <code>.npy files and their meshes into a dataset folder")
    im.add_argument("grasps", help="folder of <code>.npy files")
    im.add_argument("--meshes", help="meshdata layout (<code>/coacd/decomposed.obj) or flat mesh folder "
                                     "(dexgraspnet, bimangrasp)")
    im.add_argument("--format", required=True, choices=("dexgraspnet", "bimangrasp", *STORE_FORMATS),
                    help="the anchors' .npy formats, DexGraspBench's per-grasp files, or Parquet shards")
    im.add_argument("--out", required=True, help="dataset folder to write")
    im.add_argument("--trust-pickle", action="store_true", help="allow reading pickles (they can run code)")
    im.add_argument("--force", action="store_true", help="redo an import made with other settings in --out")
    cli.add_any_size(im)
    mg = sub.add_parser("merge", help="merge dataset folders of one kind (different objects) into one")
    mg.add_argument("datasets", nargs="+", help="two or more dataset folders (manifest.json) of one kind")
    mg.add_argument("--out", required=True, help="dataset folder to write (resumed if it exists)")
    mg.add_argument("--force", action="store_true", help="redo a merge of other inputs in --out")
    mg.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _check_import_sizes(args) -> None:
    """Before an import writes anything: every object at its grasps' scales within the hands' size
    range (objects.check_object_size), unless --any-size."""
    import torch

    from .hand import ShadowHand
    from .objects import check_object_size, load_object
    from .store.bimangrasp import read_bimangrasp
    from .store.dexgraspnet import read_dexgraspnet
    from .store.meshes import find_mesh

    right = ShadowHand("right", dtype=torch.float64)
    left = ShadowHand("left", dtype=torch.float64) if args.format == "bimangrasp" else None
    for path in sorted(Path(args.grasps).glob("*.npy")):
        if left is None:
            scale = read_dexgraspnet(path, right, args.trust_pickle)[-1]
        else:
            scale = read_bimangrasp(path, right, left, args.trust_pickle)[-1]
        check_object_size(load_object(find_mesh(args.meshes, path.stem)), scale)


def _main(argv=None) -> int:
    import importlib

    from . import cli
    from .store import convert

    p = build_parser()
    args = p.parse_args(argv)
    cli.start(args)
    if args.command == "merge":
        return _merge(args)
    if args.command == "import" and args.format not in STORE_FORMATS and args.meshes is None:
        p.error(f"--meshes is required for --format {args.format}")
    if args.format in STORE_FORMATS:  # dhagrasp_warp.store.<format>: export_command / import_command
        module = importlib.import_module(f".store.{args.format}", __package__)
        if args.command == "export":
            cli.check_dataset(args.dataset)
            cli.check_out_dir(args.out)
            print(module.export_command(args.dataset, args.out))
        else:
            cli.check_in_path(args.grasps, "GRASPS", "dir")
            cli.check_out_dir(args.out)
            print(module.import_command(args.grasps, args.out, args.trust_pickle))
    elif args.command == "export":
        cli.check_dataset(args.dataset)
        cli.check_out_dir(args.out)
        files = convert.export_dataset(args.dataset, args.out, args.format, force=args.force)
        print(f"wrote {len(files)} {args.format} files to {args.out}")
    else:
        cli.check_in_path(args.grasps, "GRASPS", "dir")
        cli.check_in_path(args.meshes, "--meshes", "dir")
        cli.check_out_dir(args.out)
        if not args.any_size:
            _check_import_sizes(args)
        codes = convert.import_files(args.grasps, args.meshes, args.out, args.format, args.trust_pickle,
                                     force=args.force)
        print(f"imported {len(codes)} objects into {args.out}")
    return 0


def _merge(args) -> int:
    from tqdm import tqdm

    from . import cli
    from .store.merge import merge_datasets

    for folder in args.datasets:
        cli.check_dataset(folder)
    cli.check_out_dir(args.out)
    bar = None if args.quiet else (lambda items: tqdm(items, desc="merge", unit="obj"))
    manifest = merge_datasets(args.datasets, args.out, force=args.force, progress=bar)
    print(f"merged {len(args.datasets)} datasets, {len(manifest['objects'])} objects -> {args.out}")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.dataset export|import|merge``: convert to and from the anchors' .npy formats,
    or merge dataset folders;
    bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from . import cli

    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""``python -m dhagrasp_warp.dir2grasp train DATA --out CKPT`` and ``predict DATA --dir2grasp CKPT --out DIR``.

train: fit Dir2Grasp on a dual-hand dataset folder (SymOpt output). ``--no-translation-scaling``
and ``--no-maps`` (L_con = L_part = 0) are the paper's ablations.
predict: for every grasp of a dataset folder, generate a grasp from that grasp's own affordance
directions (its contact labels) and write the results as a dataset folder, ready for
``python -m dhagrasp_warp.evaluate`` (held-out objects: ``--objects``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..store.errors import DatasetError
from ..store.layout import grasps_path, mesh_relpath
from ..store.reader import Dataset
from ..store.writer import DatasetWriter, check_checkpoint, refuse_own_input


PROG = "python -m dhagrasp_warp.dir2grasp"


def build_parser() -> argparse.ArgumentParser:
    from .. import cli
    from .model import Dir2GraspConfig
    from .train import TrainConfig
    from .tta import add_cli_arguments

    p = cli.ArgumentParser(prog=PROG, description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a Dir2Grasp checkpoint")
    t.add_argument("data", help="dual-hand dataset folder")
    t.add_argument("--out", required=True,
                   help="checkpoint file to write (beside it: OUT.loss.csv / .png, the loss terms per epoch)")
    t.add_argument("--epochs", type=cli.positive_int, default=TrainConfig.epochs, help="training epochs")
    t.add_argument("--max-minutes", type=cli.positive_float,
                   help="stop after the epoch that passes this wall time (default: no limit)")
    t.add_argument("--resume", action="store_true",
                   help="go on from OUT's state file (OUT with .resume.pt, written every --checkpoint-minutes)")
    t.add_argument("--checkpoint-minutes", type=cli.positive_float, default=TrainConfig.checkpoint_minutes,
                   help="how often the state file is rewritten (default: %(default)s)")
    t.add_argument("--batch-size", type=cli.positive_int, default=TrainConfig.batch_size, help="grasps per batch")
    t.add_argument("--lr", type=cli.positive_float, default=TrainConfig.lr, help="Adam step size")
    t.add_argument("--points", type=cli.positive_int, default=Dir2GraspConfig.n_points, help="object points per sample")
    t.add_argument("--width", type=cli.positive_int, default=Dir2GraspConfig.width, help="network width")
    t.add_argument("--hand-points", type=cli.positive_int, default=TrainConfig.hand_points,
                   help="surface points per hand for L_pen")
    t.add_argument("--no-translation-scaling", action="store_true", help="regress tau, not tau / d")
    t.add_argument("--no-maps", action="store_true", help="drop L_con and L_part")
    t.add_argument("--val-fraction", type=cli.positive_float, default=None, metavar="F",
                   help="hold out this share of each category's training objects (by object) and keep the weights of "
                        "the epoch with the lowest held-out L2 (default: none held out, the last epoch's weights)")
    t.add_argument("--val-objects", nargs="+", default=None, metavar="CODE",
                   help="instead of --val-fraction: hold out exactly these objects (e.g. a validation split's "
                        "test.txt; left out of the training objects), the same way")
    t.add_argument("--patience", type=cli.positive_int, default=None, metavar="N",
                   help="with --val-fraction or --val-objects: stop after N epochs without a lower held-out L2 "
                        "(default: no stop)")
    q = sub.add_parser("predict", help="regenerate a dataset's grasps from their own directions")
    q.add_argument("data", help="dual-hand dataset folder")
    q.add_argument("--dir2grasp", required=True, help="checkpoint")
    q.add_argument("--out", required=True, help="dataset folder to write")
    add_cli_arguments(q)
    q.add_argument("--directions-from", metavar="DATASET",
                   help="take each grasp's affordance directions from this dataset (e.g. text2dir predict's "
                        "output of the same labelled data) instead of its contact labels")
    t.add_argument("--force", action="store_true", help="overwrite a checkpoint at --out without --resume")
    q.add_argument("--force", action="store_true", help="replace an --out predicted with other settings")
    for s in (t, q):
        cli.add_objects(s)
        cli.add_device(s)
        s.add_argument("--seed", type=int, default=0, help="seed of the samples and the network")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _check(args) -> None:
    """Before any work: the rules on the output (they read nothing), then the inputs and the device;
    predict's checkpoint and directions are checked once its writer has applied the output rule."""
    from .. import cli

    cli.start(args, args.device)
    if args.command == "train":
        cli.check_out_file(args.out)
        refuse_own_input(args.out, [args.data])
        for path in (Path(args.out), Path(args.out).with_suffix(".resume.pt")):   # the checkpoint rule
            check_checkpoint(path, args.resume, args.force)
        if args.val_fraction is not None and not args.val_fraction < 1:
            raise cli.InputError(f"--val-fraction: a share of the objects below 1, got {args.val_fraction}")
        if args.val_fraction is not None and args.val_objects:
            raise cli.InputError("--val-fraction and --val-objects: give one of them (both choose the held-out objects)")
        if args.patience is not None and args.val_fraction is None and not args.val_objects:
            raise cli.InputError("--patience needs --val-fraction or --val-objects (a held-out set to be patient about)")
    cli.check_dataset(args.data, args.objects, "DATA")
    if args.command == "train" and args.val_objects:
        cli.check_dataset(args.data, args.val_objects, "DATA")
    if args.command == "predict":
        cli.check_out_dir(args.out)


def _check_predict_inputs(args) -> None:
    from .. import cli

    cli.check_in_path(args.dir2grasp, "--dir2grasp", "file")
    if args.directions_from:
        cli.check_in_path(args.directions_from, "--directions-from", "dir")


LOSS_CURVES = {"total": "L2", "hand": "L_hand", "con": "L_con", "part": "L_part", "pen": "L_pen"}
LABEL_KEYS = ("label", "right_part", "left_part")  # carried to the output, for evaluate's semantic rates


def _directions(ds, code: str, n: int):
    """(n, 2, 6, 3) directions and (n, 2, 6) masks of the Dataset ``ds``'s grasps of ``code`` (e.g.
    Text2Dir's ``predict`` output of the same labelled dataset: same rows)."""
    g = ds.grasps(code, ("right_directions", "left_directions", "right_mask", "left_mask"))
    if len(g["right_directions"]) != n:
        raise DatasetError(f"{grasps_path(ds.folder, code)}: {len(g['right_directions'])} grasps, the dataset has {n}")
    D = np.stack((g["right_directions"], g["left_directions"]), 1).astype(np.float32)
    M = np.stack((g["right_mask"], g["left_mask"]), 1).astype(np.float32)
    return D, M


def predict_writer(data, out, settings: dict, directions=None, force: bool = False, checkpoint=None) -> DatasetWriter:
    """The writer of Dir2Grasp's predictions ``out`` of the dataset ``data`` (applies the output rule)."""
    return DatasetWriter(out, "dual-hand", "dir2grasp", config=settings, count_key="kept", force=force,
                         inputs={"data": str(data), "directions": None if directions is None else str(directions)},
                         input_paths=[data, directions, checkpoint])


def predict(data, model, out, codes=None, tta=None, device="cpu", seed: int = 0, directions=None,
            force: bool = False, writer: DatasetWriter | None = None, progress: bool = False) -> int:
    """Write one generated grasp per grasp of ``data`` to the dataset folder ``out``, from that grasp's
    own affordance directions (its contact labels) or, with ``directions`` (a dataset folder with the
    same grasps, e.g. Text2Dir's predictions), from those. The grasps' LABEL_KEYS are carried over.
    ``progress``: a bar over the objects."""
    import torch
    from tqdm import tqdm

    from ..generate import generate
    from .train import build_training_set

    settings = {"seed": seed, "tta": None if tta is None else tta.to_json(), "codes": codes}
    writer = writer or predict_writer(data, out, settings, directions, force)
    ds, given = Dataset(data), None if directions is None else Dataset(directions)
    entries, total, empty = [], 0, []
    for code in tqdm(codes or ds.codes, desc="predicting", unit="obj", disable=not progress):
        src = ds.grasps(code)
        if len(src.get("right_pose", ())) == 0:   # nothing to regenerate (e.g. labels whose balancing dropped them all)
            empty.append(code)
            continue
        ts = build_training_set(data, model.cfg.n_points, device, [code], seed)
        rows = ts.row.cpu().numpy()
        D, M = ts.directions, ts.mask
        if given is not None:
            D, M = (torch.as_tensor(x[rows], device=device) for x in _directions(given, code, len(src["right_pose"])))
        obj = ds.load_object(code)
        arrays = {k: [] for k in ("right_pose", "left_pose", "scale", "e_t_init", "e_t")}
        for c in range(len(ts.codes)):
            idx = torch.nonzero(ts.cloud == c)[:, 0]
            s = ts.scale[c]
            gen = generate(replace(obj, scale=s), D[idx], M[idx], model, tta, device, seed)
            for k in arrays:
                arrays[k].append(np.full(len(idx), s, np.float32) if k == "scale" else getattr(gen, k))
        arrays = {k: np.concatenate(v) for k, v in arrays.items()}
        arrays.update({k: src[k][rows] for k in LABEL_KEYS if k in src})
        entry = {**ds.objects[code], "mesh": mesh_relpath(code), "kept": len(rows)}
        writer.write(code, obj, arrays, entry)
        entries.append(entry)
        total += len(rows)
    writer.finish(model={"config": model.cfg.to_json(), "epochs_run": model.meta.get("epochs_run"),
                         "trained_on": model.meta.get("data", {}).get("dataset")},
                  seed=seed, tta=None if tta is None else tta.to_json(), objects=entries, without_grasps=empty)
    return total


def _main(argv=None) -> int:
    args = parse_args(argv)
    _check(args)
    from .model import Dir2Grasp, Dir2GraspConfig
    from .tta import config_from_cli

    if args.command == "train":
        from ..resume import write_loss_history
        from .losses import LossConfig
        from .train import TrainConfig, build_training_set, given_held_out, held_out_split, train

        model_cfg = Dir2GraspConfig(n_points=args.points, width=args.width,
                                    scale_translation=not args.no_translation_scaling)
        loss_cfg = LossConfig(lambda_con=0.0, lambda_part=0.0) if args.no_maps else LossConfig()
        cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                          hand_points=args.hand_points, seed=args.seed, max_minutes=args.max_minutes,
                          checkpoint_minutes=args.checkpoint_minutes, patience=args.patience)
        codes, held, val = args.objects, None, None
        if args.val_objects:
            codes, held = given_held_out(args.data, args.objects, args.val_objects)
        elif args.val_fraction is not None:
            codes, held = held_out_split(args.data, args.objects, args.val_fraction, args.seed)
        if held is not None:
            val = build_training_set(args.data, args.points, args.device, held, args.seed, progress=True)
        ts = build_training_set(args.data, args.points, args.device, codes, args.seed, progress=True)
        model, history = train(ts, model_cfg, loss_cfg, cfg, args.device, progress=True,
                               state=Path(args.out).with_suffix(".resume.pt"), resume=args.resume, val=val)
        model.save(args.out, model.meta)
        curves = LOSS_CURVES if val is None else {**LOSS_CURVES, "val_total": "L2, held-out objects"}
        write_loss_history(history, Path(args.out).with_suffix(".loss"), curves, "Dir2Grasp training")
        kept = "last epoch" if val is None else (f"held out {len(set(val.codes))} objects ({len(val)} grasps); "
                                                 f"weights of epoch {model.meta['best_epoch']}")
        print(f"trained on {len(ts)} grasps of {len(set(ts.codes))} objects; {kept}: "
              f"{json.dumps({k: round(v, 5) for k, v in model.meta['history'][-1].items()})}; wrote {args.out}")
    else:
        tta = config_from_cli(args)
        settings = {"checkpoint": args.dir2grasp, "seed": args.seed, "tta": None if tta is None else tta.to_json(),
                    "codes": args.objects}
        writer = predict_writer(args.data, args.out, settings, args.directions_from, args.force,
                                args.dir2grasp)   # the output rule, before any work
        _check_predict_inputs(args)
        model = Dir2Grasp.load(args.dir2grasp, args.device)
        n = predict(args.data, model, args.out, args.objects, tta, args.device, args.seed, args.directions_from,
                    writer=writer, progress=True)
        print(f"wrote {n} grasps to {args.out}")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.dir2grasp``; bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from .. import cli

    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())

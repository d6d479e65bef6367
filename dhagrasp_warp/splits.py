"""Train / test splits by object, never by grasp (DHAGrasp Sec. VI: "unseen" objects).

Every grasp of an object lands on the side its object is on, so a test object is never seen in
training. Within each category a seeded share ``test_fraction`` of the objects (at least one
where the category has two or more) goes to the test side, so every category is on both sides.

    python -m dhagrasp_warp.splits DATA --out SPLIT [--test-fraction 0.2] [--seed 0]
    python -m dhagrasp_warp.splits --demo-variants 30 --out SPLIT     # demo codes, no data needed
    python -m dhagrasp_warp.splits DATA --objects $(cat SPLIT/train.txt) --out VAL   # a validation split of the training side

writes ``SPLIT/train.txt`` and ``SPLIT/test.txt`` (one object code a line, sorted) and
``SPLIT/split.json`` (the settings and counts); the training commands then take
``--codes $(cat SPLIT/train.txt)`` (Text2Dir) or ``--objects $(cat SPLIT/train.txt)`` (Dir2Grasp).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from . import cli
from .store.atomic import atomic_write_text
from .store.reader import Dataset


def split_objects(codes: Sequence[str], categories: Mapping[str, str] | None = None,
                  test_fraction: float = 0.2, seed: int = 0) -> tuple[list[str], list[str]]:
    """(train codes, test codes), disjoint, covering ``codes``, each sorted.

    ``categories`` maps a code to its category (codes missing from it or mapped to None, or no
    mapping, form one group). Per group of n objects, round(test_fraction * n) of them (at least 1 when n >= 2, at
    most n - 1) are drawn for the test side by ``numpy.random.default_rng([seed, group index])``,
    groups in sorted order: the same codes and seed give the same split."""
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    codes = list(codes)
    if len(set(codes)) != len(codes):
        dup = sorted({c for c in codes if codes.count(c) > 1})
        raise ValueError(f"duplicate object codes: {', '.join(dup[:5])}")
    groups: dict[str, list[str]] = {}
    for c in codes:
        groups.setdefault((categories or {}).get(c) or "", []).append(c)   # None (no category) as missing
    train, test = [], []
    for gi, name in enumerate(sorted(groups)):
        members = sorted(groups[name])
        n = len(members)
        k = 0 if n < 2 else min(n - 1, max(1, round(test_fraction * n)))
        pick = set(np.random.default_rng([seed, gi]).permutation(n)[:k].tolist())
        for i, c in enumerate(members):
            (test if i in pick else train).append(c)
    return sorted(train), sorted(test)


def write_split(folder: str | Path, train: Sequence[str], test: Sequence[str], settings: dict | None = None) -> Path:
    """Write ``train.txt``, ``test.txt`` and ``split.json`` to ``folder`` (atomically each)."""
    overlap = sorted(set(train) & set(test))
    if overlap:
        raise ValueError(f"objects on both sides of the split: {', '.join(overlap[:5])}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "train.txt", "".join(f"{c}\n" for c in sorted(train)))
    atomic_write_text(folder / "test.txt", "".join(f"{c}\n" for c in sorted(test)))
    info = {"train": len(train), "test": len(test), **(settings or {})}
    atomic_write_text(folder / "split.json", json.dumps(info, indent=2))
    return folder


def read_codes(path: str | Path) -> list[str]:
    """The codes of a ``train.txt`` / ``test.txt`` file (blank lines and ``#`` comments skipped)."""
    lines = Path(path).read_text().splitlines()
    return [s for s in (line.split("#", 1)[0].strip() for line in lines) if s]


def main(argv=None) -> int:
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m dhagrasp_warp.splits", description=__doc__.split("\n")[0])
    p.add_argument("data", nargs="?", help="dataset folder (manifest.json): split its objects")
    p.add_argument("--demo-variants", type=int, metavar="N",
                   help="split the demo codes demo-<category>-<000..N-1> instead of a dataset's objects")
    p.add_argument("--out", required=True, help="folder for train.txt, test.txt and split.json")
    p.add_argument("--test-fraction", type=float, default=0.2, help="share of each category's objects held out (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    cli.add_objects(p, "split only these of the dataset's objects (e.g. a split's train.txt, for a validation split)")
    args = p.parse_args(argv)
    try:
        if (args.data is None) == (args.demo_variants is None):
            raise ValueError("give a dataset folder or --demo-variants N (one of them)")
        if args.demo_variants is not None:
            from .demo import demo_codes

            codes = demo_codes(args.demo_variants)
            categories = {c: c.split("-")[1] for c in codes}
            source = {"demo_variants": args.demo_variants}
        else:
            ds = Dataset(args.data)
            codes = ds.codes
            if not codes:
                raise ValueError(f"{args.data}: the manifest lists no objects")
            categories = {c: e["category"] for c, e in ds.objects.items() if e.get("category")}
            source = {"dataset": str(args.data)}
            if args.objects:
                unknown = sorted(set(args.objects) - set(codes))
                if unknown:
                    raise ValueError(f"{args.data}: --objects not in the dataset: {', '.join(unknown[:5])}")
                codes, source["objects"] = sorted(set(args.objects)), len(set(args.objects))
        if args.objects and args.data is None:
            raise ValueError("--objects needs a dataset folder")
        train, test = split_objects(codes, categories, args.test_fraction, args.seed)
        write_split(args.out, train, test, {**source, "test_fraction": args.test_fraction, "seed": args.seed})
    except ValueError as e:  # DatasetError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{len(train)} train / {len(test)} test objects -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

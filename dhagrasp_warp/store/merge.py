"""Several dataset folders of one kind into one: every object's mesh (and part labels), grasps, extra files
and entry as they are, through :class:`~.writer.DatasetWriter` (atomic writes, resume, the output rule).

The inputs must hold the same kind of dataset from the same generator and no object twice; the merged
manifest records each input's folder, settings and totals (``inputs.datasets``), and its ``config`` is the
list of the inputs' settings, so a rerun over other inputs is refused unless forced. Totals that every input
reports as a number are summed; the inputs' ``skipped`` lists are joined.
"""

from __future__ import annotations

from pathlib import Path

from .errors import DatasetError
from .layout import EXTRA_FOLDERS, versions
from .reader import Dataset, read_npz
from .writer import DatasetWriter


def _kind(ds: Dataset) -> tuple:
    return ds.manifest.get("kind"), ds.manifest.get("generator")


def check_mergeable(datasets: list[Dataset]) -> None:
    """One kind and generator, and every object code in one input only; else a DatasetError naming the folder."""
    if len(datasets) < 2:
        raise DatasetError("merge needs at least two dataset folders")
    first = datasets[0]
    seen = {}
    for ds in datasets:
        if _kind(ds) != _kind(first):
            raise DatasetError(f"{ds.folder}: holds {ds.manifest.get('kind')} from {ds.manifest.get('generator')}, "
                               f"{first.folder} {first.manifest.get('kind')} from {first.manifest.get('generator')}: "
                               "only datasets of one kind merge")
        for code in ds.codes:
            if code in seen:
                raise DatasetError(f"{ds.folder}: object {code!r} is also in {seen[code]}; merge datasets of "
                                   "different objects")
            seen[code] = ds.folder


def _totals(datasets: list[Dataset], objects: int) -> dict:
    totals = [ds.manifest.get("totals") or {} for ds in datasets]
    keys = [k for k in totals[0] if all(isinstance(t.get(k), (int, float)) and not isinstance(t.get(k), bool)
                                        for t in totals)]
    return {**{k: sum(t[k] for t in totals) for k in keys}, "objects": objects}


def merge_datasets(inputs: list[str | Path], out: str | Path, force: bool = False, progress=None) -> dict:
    """Merge the dataset folders ``inputs`` into ``out``; returns the merged manifest. ``progress``: an
    optional wrapper of the object loop (e.g. tqdm)."""
    datasets = [Dataset(p) for p in inputs]
    check_mergeable(datasets)
    kind, generator = _kind(datasets[0])
    writer = DatasetWriter(out, kind, generator, force=force, input_paths=[ds.folder for ds in datasets],
                           config=[{"dataset": str(ds.folder), "generator": generator,
                                    "config": ds.manifest.get("config")} for ds in datasets],
                           inputs={"datasets": [{"dataset": str(ds.folder), "totals": ds.manifest.get("totals")}
                                                for ds in datasets]})
    items = [(ds, code) for ds in datasets for code in ds.codes]
    todo = writer.todo(items, code=lambda item: item[1])
    for ds, code in (progress(todo) if progress else todo):
        extra = {}
        for folder in EXTRA_FOLDERS:
            path = ds.folder / folder / f"{code}.npz"
            if path.is_file():
                extra[folder] = read_npz(path)
        writer.write(code, ds.load_object(code), ds.grasps(code), ds.entry(code), extra)
    fields, skipped = {}, [ds.manifest.get("skipped") for ds in datasets]
    if all(isinstance(v, list) for v in skipped):
        fields["skipped"] = [x for v in skipped for x in v]
    entries = writer.entries([code for _, code in items])
    return writer.finish(objects=entries, totals=_totals(datasets, len(entries)), versions=versions(), **fields)

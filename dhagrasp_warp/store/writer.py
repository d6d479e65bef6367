"""Writing a dataset folder: :class:`DatasetWriter` owns the layout, resume and the manifest, and
applies the output rule once for every command that writes a dataset.

The output rule, checked when the writer is made (before any work):

- the output must not be an input, nor lie inside one, nor hold one;
- a folder that holds a dataset of another kind or generator is refused;
- a folder whose manifest was made with other settings (``config``) is refused unless ``force``;
  with ``force`` its finished objects are redone with the new settings;
- a non-empty folder that holds no dataset is refused.

Per object the writer writes ``objects/<code>.obj``, ``grasps/<code>.npz`` and, last, the entry
``grasps/<code>.json`` (each atomically): an object is finished when its entry exists, so a kill
loses at most the object in progress. An object that kept nothing is finished too ("kept 0": its
entry is written, so a resume does not loop on it); ``retry_empty`` runs those again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Iterable

from ..objects import write_object
from .atomic import atomic_write_npz, atomic_write_text
from .errors import DatasetError
from .layout import EXTRA_FOLDERS, FORMAT, VERSION, entry_path, grasps_path, json_default, manifest_path, mesh_path, to_json
from .reader import read_json


def write_manifest(folder: str | Path, manifest: dict) -> Path:
    """Write ``folder/manifest.json`` (format and version first) atomically."""
    manifest = {"format": FORMAT, "version": VERSION, **manifest}
    return atomic_write_text(manifest_path(folder), json.dumps(manifest, indent=2, default=json_default))


def _inside(a: Path, b: Path) -> bool:
    return a == b or b in a.parents


def refuse_own_input(out: str | Path, inputs: Iterable[str | Path], what: str = "output") -> None:
    """DatasetError if ``out`` is one of ``inputs``, lies inside one or holds one."""
    o = Path(out).resolve()
    for src in inputs:
        if src is None:
            continue
        i = Path(src).resolve()
        if _inside(o, i) or _inside(i, o):
            where = "is" if o == i else ("lies inside" if _inside(o, i) else "holds")
            raise DatasetError(f"{out}: the {what} {where} the input {src}; choose another --out")


def check_checkpoint(path: str | Path, resume: bool = False, force: bool = False) -> None:
    """The checkpoint rule: an existing checkpoint ``path`` is overwritten only with ``resume`` (go on
    training it) or ``force``; a folder there is refused."""
    path = Path(path)
    if path.is_dir() and path.suffix:
        raise DatasetError(f"{path}: is a folder, expected a checkpoint file")
    if path.exists() and not (resume or force):
        raise DatasetError(f"{path}: a checkpoint exists; pass --resume to go on training it or --force to "
                           "overwrite it")


def _differing(a: dict, b: dict) -> list[str]:
    if not isinstance(a, dict) or not isinstance(b, dict):
        return ["config"]
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


class DatasetWriter:
    """A dataset folder opened for writing by one command (``kind``: e.g. "dual-hand"; ``generator``:
    e.g. "symopt"); ``config`` is the run's settings as JSON, ``inputs`` what the manifest records
    of its inputs, ``input_paths`` the folders and files it reads (the output may not overlap them).
    ``count_key`` names the entry's count of kept grasps (for "kept 0")."""

    def __init__(self, folder: str | Path, kind: str, generator: str | None, *, config=None,
                 inputs: dict | None = None, input_paths: Iterable = (), force: bool = False,
                 retry_empty: bool = False, count_key: str = "kept"):
        self.folder = Path(folder)
        self.kind, self.generator = kind, generator
        self.config = None if config is None else to_json(config)
        self.inputs = inputs if inputs is not None else {}
        self.force, self.retry_empty, self.count_key = force, retry_empty, count_key
        self._discard = False
        self._begun = False
        refuse_own_input(self.folder, input_paths)
        self.check()

    # ---------------------------------------------------------------- the output rule
    def check(self) -> None:
        """Apply the output rule to the folder as it is now (see the module docstring)."""
        out = self.folder
        if out.exists() and not out.is_dir():
            raise DatasetError(f"{out}: exists and is not a folder; choose another --out")
        if not out.is_dir():
            return
        path = manifest_path(out)
        if not path.is_file():
            if any(p.name not in ("objects", "grasps") for p in out.iterdir()):
                raise DatasetError(f"{out}: the folder is not empty and holds no dataset (no manifest.json); "
                                   "choose another --out")
            return
        try:
            old = read_json(path, "manifest")
        except DatasetError as e:
            raise DatasetError(f"{e}; choose another --out") from None
        if old.get("format") != FORMAT:
            raise DatasetError(f"{path}: holds a {old.get('format')!r} file, not a {FORMAT} manifest; "
                               "choose another --out")
        if (old.get("kind"), old.get("generator")) != (self.kind, self.generator):
            raise DatasetError(f"{out}: holds another dataset ({old.get('kind')} from {old.get('generator')}), "
                               f"not {self.kind} from {self.generator}; choose another --out")
        if self.config is not None and old.get("config") is not None and old["config"] != self.config:
            if not self.force:
                diff = ", ".join(_differing(old["config"], self.config))
                raise DatasetError(f"{out}: was made with other settings ({diff} differ); pass --force to redo it "
                                   "with these, or choose another --out")
            self._discard = True

    def begin(self) -> None:
        """Create the folder (once); with ``force`` over other settings, drop the old run's entries and
        per-object files (grasps, meshes, ``EXTRA_FOLDERS``: none is left behind for an object the new run
        does not redo) so every object is redone; record the run's kind, generator and settings in a first manifest."""
        if self._begun:
            return
        self._begun = True
        (self.folder / "grasps").mkdir(parents=True, exist_ok=True)
        if self._discard:   # entries first (they mark objects finished), then the files they named
            for pattern in ("grasps/*.json", "grasps/*.npz", "objects/*.obj", *(f"{d}/*.npz" for d in EXTRA_FOLDERS)):
                for p in self.folder.glob(pattern):
                    p.unlink()
        if self._discard or not manifest_path(self.folder).is_file():
            self.write_manifest(objects=[])

    # ---------------------------------------------------------------- objects
    def entry_path(self, code: str) -> Path:
        return entry_path(self.folder, code)

    def entry(self, code: str) -> dict | None:
        """The finished entry of ``code``, or None."""
        if self._discard and not self._begun:
            return None
        path = self.entry_path(code)
        return read_json(path, "object entry") if path.is_file() else None

    def is_done(self, code: str) -> bool:
        """Finished: its entry exists (and, with ``retry_empty``, it kept something)."""
        entry = self.entry(code)
        if entry is None:
            return False
        return not (self.retry_empty and self.kept(entry) == 0)

    def todo(self, items: Iterable, code: Callable = lambda item: item.code) -> list:
        """The ``items`` not finished yet."""
        return [item for item in items if not self.is_done(code(item))]

    def kept(self, entry: dict) -> int:
        return int(entry.get(self.count_key, 0) or 0)

    def write(self, code: str, obj, arrays: dict, entry: dict, extra: dict | None = None) -> None:
        """Write one object: its mesh, its grasps, its ``extra`` files (``{folder: arrays}``, written as
        ``<folder>/<code>.npz``, e.g. SymOpt's ``trajectories``), then its entry (which marks it finished)."""
        self.begin()
        (self.folder / "objects").mkdir(parents=True, exist_ok=True)
        write_object(obj, mesh_path(self.folder, code))   # rewritten on a rerun: the entry commits
        atomic_write_npz(grasps_path(self.folder, code), **arrays)
        for folder, more in (extra or {}).items():
            if more:
                atomic_write_npz(self.folder / folder / f"{code}.npz", **more)
        atomic_write_text(self.entry_path(code), json.dumps(entry, indent=2, default=json_default))

    def entries(self, codes: Iterable[str] | None = None) -> list[dict]:
        """The finished entries: of ``codes`` in that order, or all on disk sorted by code."""
        if codes is not None:
            return [read_json(self.entry_path(c), "object entry") for c in codes]
        grasps = self.folder / "grasps"
        return [read_json(p, "object entry") for p in sorted(grasps.glob("*.json"))] if grasps.is_dir() else []

    def empty(self, entries: Iterable[dict] | None = None) -> list[str]:
        """Codes of the finished objects that kept nothing ("kept 0")."""
        return [e["code"] for e in (self.entries() if entries is None else entries) if self.kept(e) == 0]

    # ---------------------------------------------------------------- manifest
    def write_manifest(self, **fields) -> dict:
        """Write the manifest: kind, generator, inputs, config (when given), then ``fields``."""
        head = {"kind": self.kind, "generator": self.generator, "inputs": self.inputs}
        if self.generator is None:
            del head["generator"]
        if self.config is not None:
            head["config"] = self.config
        manifest = {**head, **fields}
        (self.folder).mkdir(parents=True, exist_ok=True)
        write_manifest(self.folder, manifest)
        return manifest

    def finish(self, **fields) -> dict:
        """Write the final manifest (``fields`` after the head; ``objects`` defaults to every entry)."""
        self.begin()
        fields.setdefault("objects", self.entries())
        return self.write_manifest(**fields)

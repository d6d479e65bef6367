"""Parquet shards plus a dataset card: a dataset folder in the columnar form the Hugging Face
``datasets`` library loads (``datasets.load_dataset("parquet", data_dir=OUT)`` or
``datasets.load_dataset(OUT)``, which reads the card's ``configs``).

Layout written here::

    OUT/README.md                          dataset card: YAML header (configs, tags) + how it was made
    OUT/data/train-00000-of-0000N.parquet  one row per grasp
    OUT/objects/<code>.obj                 the normalised meshes (physical = mesh * scale)
    OUT/dhagrasp_manifest.json             the source manifest, for an exact round trip

Columns: ``code`` (string), ``grasp_index`` (int64, row in the object's grasp file), ``mesh``
(path of the mesh relative to OUT) and every per-grasp array of the grasp files: 1-D arrays as scalar
columns, (N, k) arrays (poses (N, 31), directions (N, 6, 3) flattened per row with their shape in
the schema metadata) as fixed-size lists. dtypes are kept, so the round trip is exact.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .atomic import atomic_save_npz, atomic_write_text
from .errors import DatasetError
from .reader import Dataset
from .writer import write_manifest

SHAPES_KEY = b"dhagrasp_shapes"


def _table(code: str, grasps: dict[str, np.ndarray], mesh: str):
    import pyarrow as pa

    n = len(grasps["right_pose"])
    columns = {"code": pa.array([code] * n, pa.string()), "grasp_index": pa.array(np.arange(n), pa.int64()),
               "mesh": pa.array([mesh] * n, pa.string())}
    shapes = {}
    for key, a in grasps.items():
        if len(a) != n:
            raise DatasetError(f"{code}: array {key!r} has {len(a)} rows, the grasps {n}")
        if a.ndim == 1:
            columns[key] = pa.array(a.tolist() if a.dtype.kind == "U" else a)
        else:
            shapes[key] = list(a.shape[1:])
            flat = np.ascontiguousarray(a.reshape(n, -1))
            columns[key] = pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])
    table = pa.table(columns)
    return table.replace_schema_metadata({SHAPES_KEY: json.dumps(shapes).encode()})


def dataset_card(manifest: dict, rows: int, shards: int, columns: list[str]) -> str:
    """README.md text: YAML header for the Hub/``datasets`` and how the data was made (manifest)."""
    generator = manifest.get("generator", "unknown")
    kind = manifest.get("kind", "unknown")
    header = ["---", "configs:", "- config_name: default", "  data_files:", "  - split: train",
              "    path: data/*.parquet", "tags:", "- robotics", "- dexterous-grasping",
              "- dual-hand" if kind.startswith("dual") else "- single-hand", "- shadow-hand", "---", ""]
    body = [f"# dhagrasp-warp grasp dataset ({kind})", "",
            f"{rows} grasps on {len(manifest.get('objects', []))} objects in {shards} Parquet shard(s), "
            f"written by dhagrasp-warp's `python -m dhagrasp_warp.dataset export --format parquet`.", "",
            "## How it was made", "", f"- generator: `{generator}`",
            f"- inputs: `{json.dumps(manifest.get('inputs', {}))}`",
            f"- versions: `{json.dumps(manifest.get('versions', {}))}`"]
    for key in ("device", "wall_time", "totals"):
        if key in manifest:
            body.append(f"- {key}: `{json.dumps(manifest[key])}`")
    body += ["", "Configuration:", "", "```json", json.dumps(manifest.get("config", {}), indent=2), "```", "",
             "## Columns", "", ", ".join(f"`{c}`" for c in columns), "",
             "A pose is `[t (3), rot6d (6), 22 joints in DexGraspNet order]`: the palm frame in the frame of "
             "`mesh` times `scale` (metres); the left hand is the exact mirror of the right ShadowHand. "
             "The full source manifest is `dhagrasp_manifest.json`.", "",
             "```python", "import datasets", "ds = datasets.load_dataset(\"parquet\", data_dir=\"THIS_FOLDER\")",
             "```", ""]
    return "\n".join(header + body)


def export_parquet(folder: str | Path, out: str | Path, rows_per_shard: int = 100_000) -> list[Path]:
    """Write the dataset ``folder`` as Parquet shards + card + meshes under ``out``; returns the shards."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..objects import write_object

    if rows_per_shard < 1:
        raise ValueError(f"rows_per_shard must be >= 1, got {rows_per_shard}")
    ds, out = Dataset(folder), Path(out)
    tables = []
    for code in ds.codes:
        mesh = f"objects/{code}.obj"
        write_object(ds.load_object(code), out / mesh)
        tables.append(_table(code, ds.grasps(code), mesh))
    shapes = {}
    for t in tables:
        shapes.update(json.loads(t.schema.metadata[SHAPES_KEY]))
    table = pa.concat_tables(tables, promote_options="default").replace_schema_metadata(
        {SHAPES_KEY: json.dumps(shapes).encode()})
    n_shards = max(1, -(-table.num_rows // rows_per_shard))
    written = []
    for k in range(n_shards):
        path = out / "data" / f"train-{k:05d}-of-{n_shards:05d}.parquet"
        tmp = path.with_name(f".{path.name}.tmp")
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table.slice(k * rows_per_shard, rows_per_shard), tmp)
        tmp.replace(path)
        written.append(path)
    atomic_write_text(out / "dhagrasp_manifest.json", json.dumps(ds.manifest, indent=2))
    atomic_write_text(out / "README.md", dataset_card(ds.manifest, table.num_rows, n_shards, table.column_names))
    return written


def import_parquet(src: str | Path, out: str | Path) -> list[str]:
    """Read the Parquet shards of ``src`` back into a dataset folder ``out`` (the inverse of
    :func:`export_parquet`: same arrays, dtypes and order)."""
    import pyarrow.parquet as pq

    from ..objects import load_object, write_object

    src, out = Path(src), Path(out)
    shards = sorted((src / "data").glob("*.parquet"))
    if not shards:
        raise DatasetError(f"{src}: no data/*.parquet shards")
    try:
        table = pq.ParquetDataset(shards).read() if len(shards) > 1 else pq.read_table(shards[0])
    except Exception as e:  # pyarrow raises its own error types for damaged files
        raise DatasetError(f"{src}: unreadable Parquet ({e})") from e
    meta = pq.read_schema(shards[0]).metadata or {}
    shapes = json.loads(meta.get(SHAPES_KEY, b"{}"))
    for key in ("code", "grasp_index", "mesh", "right_pose", "scale"):
        if key not in table.column_names:
            raise DatasetError(f"{src}: column {key!r} is missing")
    codes = table.column("code").to_pylist()
    manifest_path = src / "dhagrasp_manifest.json"
    base = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    entries_by_code = {e["code"]: e for e in base.get("objects", [])}
    entries = []
    for code in dict.fromkeys(codes):
        rows = np.flatnonzero(np.asarray(codes) == code)
        part = table.take(rows)
        order = np.argsort(part.column("grasp_index").to_numpy(), kind="stable")
        arrays = {}
        for key in part.column_names:
            if key in ("code", "grasp_index", "mesh"):
                continue
            col = part.column(key).combine_chunks()
            if key in shapes:
                a = col.values.to_numpy(zero_copy_only=False).reshape(len(part), *shapes[key])
            elif col.type == "string" or str(col.type) in ("string", "large_string"):
                a = np.array(col.to_pylist(), dtype=str)
            else:
                a = col.to_numpy(zero_copy_only=False)
            arrays[key] = a[order]
        mesh = part.column("mesh")[0].as_py()
        write_object(load_object(src / mesh), out / "objects" / f"{code}.obj")
        atomic_save_npz(out / "grasps" / f"{code}.npz", **arrays)
        entry = {k: v for k, v in entries_by_code.get(code, {}).items() if k not in ("code", "mesh")}
        entries.append({**entry, "code": code, "mesh": f"objects/{code}.obj"})
    manifest = {k: v for k, v in base.items() if k not in ("format", "version", "objects")}
    write_manifest(out, {**manifest, "imported_from": {"format": "parquet", "path": str(src)}, "objects": entries})
    return [e["code"] for e in entries]


def export_command(folder, out) -> str:
    """``dataset export --format parquet``."""
    shards = export_parquet(folder, out)
    return f"wrote {len(shards)} parquet shard(s) and a dataset card to {out}"


def import_command(src, out, trust_pickle: bool = False) -> str:
    """``dataset import --format parquet`` (Parquet holds no pickles: ``trust_pickle`` is unused)."""
    codes = import_parquet(src, out)
    return f"imported {len(codes)} objects into {out}"

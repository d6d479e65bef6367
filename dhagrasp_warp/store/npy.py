"""The anchors' pickled ``.npy`` lists (DexGraspNet's and BimanGrasp's grasp files): reading only
when the caller trusts the file (a pickle can run code), writing atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import DatasetError
from .reader import check_poses


def read_npy_list(path: str | Path, trust_pickle: bool) -> list[dict]:
    """Load a pickled .npy list of dicts with a ``'scale'``, only when the caller trusts the file."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file is missing")
    if not trust_pickle:
        raise DatasetError(f"{path}: anchors' .npy files are pickles, which run code when loaded; "
                           "pass --trust-pickle (trust_pickle=True) if you trust this file")
    with open(path, "rb") as f:
        magic = f.read(6)
    if magic != b"\x93NUMPY":
        raise DatasetError(f"{path}: not a .npy file (no NumPy header)")
    try:
        data = np.load(path, allow_pickle=True)
        entries = list(data.tolist() if isinstance(data, np.ndarray) and data.dtype == object else data)
    except Exception as e:   # a damaged pickle raises almost any type
        raise DatasetError(f"{path}: unreadable .npy ({type(e).__name__}: {e})") from e
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "scale" not in e:
            raise DatasetError(f"{path}: entry {i} is not a dict with a 'scale'")
    return entries


def scales(entries: list[dict], path: str | Path) -> np.ndarray:
    """The entries' ``scale`` values (N,), each a positive finite number."""
    try:
        s = np.array([float(e["scale"]) for e in entries], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{path}: a 'scale' is not a number ({e})") from e
    if not (np.isfinite(s) & (s > 0)).all():
        raise DatasetError(f"{path}: every 'scale' must be a positive finite number")
    return s


def poses(hand, dicts: list[dict], path: str | Path, key: str) -> np.ndarray:
    """(N, 31) poses of ``hand`` from the entries' joint dicts under ``key``; checked finite."""
    for i, e in enumerate(dicts):
        if not isinstance(e.get(key), dict):
            raise DatasetError(f"{path}: entry {i} has no {key!r} dict")
    try:
        out = hand.pose_from_qpos([e[key] for e in dicts]).cpu().numpy()
    except (ValueError, TypeError, KeyError, RuntimeError) as err:
        raise DatasetError(f"{path}: {type(err).__name__}: {err}") from err
    return check_poses(out, f"{path} {key}")


def write_npy_list(path: str | Path, entries: list) -> Path:
    """Write ``entries`` as a pickled object .npy (the anchors' format), atomically."""
    arr = np.empty(len(entries), dtype=object)
    arr[:] = entries
    return atomic_write(path, lambda f: np.save(f, arr, allow_pickle=True))

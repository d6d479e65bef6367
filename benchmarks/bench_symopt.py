"""SymOpt throughput: proposals processed (scored, optimised or discarded) per second, and memory.

Runs the library's per-object SymOpt (``symopt_object``) on demo objects whose shipped seed grasps
are jittered up to ``--sources`` right-hand grasps each (N x N proposals per object), or on a
DexGraspNet folder (``--dexgraspnet GRASPS MESHES``), on every ``--device`` in one process, and
prints a table with the ratio of each device to the first. Not a test; run on the GPU machine:

    python benchmarks/bench_symopt.py --device cuda cpu --cpu-sources 24

``--job``: the real job end to end, from files to dataset folder (``run_symopt``: loading the sources,
the source filter, mirror plane and scoring, the optimisation, the full-geometry check, measurements,
squeeze poses and the atomic writes): the DexGraspNet folder (``--dexgraspnet GRASPS MESHES``, pickled
files, read as trusted) plus the first ``--objects`` demo objects together, with the per-object path
(``stream_objects=1``) as the baseline and the stream of all objects (``--stream-objects``, default all)
in the same process, after a warm-up run (kernel compilation) that is not timed. Prints proposals/s from
the wall time, peak torch GPU memory (``torch.cuda.max_memory_allocated``, reset per run) and Warp's
memory-pool high-water mark (process-wide), and whether the two datasets' grasp files are byte-identical:

    python benchmarks/bench_symopt.py --job --device cuda --dexgraspnet DATASET MESHDATA --objects 27 --sources 100
    python benchmarks/bench_symopt.py --job --device cpu                      # the CPU default, about a minute
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from dhagrasp_warp.pose import JOINTS, N_JOINTS, POSE_DIM, TRANSLATION
from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.kernels.hand_sdf import GRID_SPACING
from dhagrasp_warp.symopt import SymOptConfig, symopt_object


def demo_inputs(n_objects: int, n_sources: int, seed: int, cfg: SymOptConfig):
    """(object, right_pose, scale) of the first demo objects: their shipped seed grasps, jittered,
    ``n_sources`` of them that pass SymOpt's source filter (so that N x N proposals are made)."""
    from dhagrasp_warp.demo import demo_objects
    from dhagrasp_warp.seed import load_demo_seeds
    from dhagrasp_warp.symopt.core import filter_sources

    seeds = load_demo_seeds()
    hands = DualHands.build(cfg.hand_points, "cpu", cfg.seed)
    rng = np.random.default_rng(seed)
    out = []
    for obj in [o for o in demo_objects() if o.code in seeds][:n_objects]:
        pose, scale = seeds[obj.code]["right_pose"], seeds[obj.code]["scale"]
        k = rng.integers(0, len(pose), 8 * n_sources)
        jitter = np.zeros((len(k), POSE_DIM), np.float32)
        jitter[:, TRANSLATION] = rng.normal(0, 5e-4, (len(k), 3))
        jitter[:, JOINTS] = rng.normal(0, 0.01, (len(k), N_JOINTS))
        cand, cand_scale = pose[k] + jitter, scale[k]
        surface = obj.sample_surface(cfg.n_object_points, seed=cfg.seed)[0]
        ok = np.zeros(len(k), bool)
        for s in np.unique(cand_scale):
            rows = np.flatnonzero(cand_scale == s)
            pts = torch.as_tensor(surface * s, dtype=torch.float32)[None]
            ok[rows] = filter_sources(hands, pts, torch.as_tensor(cand[rows]), cfg)[0]
        take = np.flatnonzero(ok)[:n_sources]
        out.append((obj, cand[take], cand_scale[take]))
    return out


def dexgraspnet_inputs(grasps: str, meshes: str, n_objects: int, n_sources: int):
    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.symopt import dexgraspnet_sources

    out = []
    for src in dexgraspnet_sources(grasps, meshes, True, ShadowHand("right"))[:n_objects]:
        obj, pose, scale = src.load()
        out.append((obj, pose[:n_sources], scale[:n_sources]))
    return out


def run(inputs, cfg: SymOptConfig, device: str, grids: bool = True):
    hands = DualHands.build(cfg.hand_points, device, cfg.seed, GRID_SPACING if grids else None)
    label = device if grids else f"{device}, no grids"
    obj, pose, scale = inputs[0]
    symopt_object(obj, pose[:8], scale[:8], hands, cfg, device)          # warm-up: kernel compile, caches
    rows = []
    for obj, pose, scale in inputs:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        _, counts, _ = symopt_object(obj, pose, scale, hands, cfg, device)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        dt = time.perf_counter() - t0
        mem = torch.cuda.max_memory_allocated() / 2**20 if device.startswith("cuda") else float("nan")
        rows.append(dict(device=label, object=obj.code, seconds=dt, rate=counts["proposals"] / dt, mem=mem, **counts))
    return rows


def job_sources(dexgraspnet, n_demo: int) -> list:
    """The run's sources: every object of the DexGraspNet folder (if given), then the first ``n_demo`` demo objects."""
    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.symopt import demo_sources, dexgraspnet_sources

    sources = dexgraspnet_sources(*dexgraspnet, True, ShadowHand("right")) if dexgraspnet else []
    return sources + demo_sources()[:n_demo]


def job_parser(description: str) -> argparse.ArgumentParser:
    """A parser with the real job's inputs (``--device``, ``--dexgraspnet``, ``--objects``, ``--sources``), for the
    benchmarks that sweep a setting over it; check them with :func:`check_job_args`."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--device", default="cpu")
    p.add_argument("--dexgraspnet", nargs=2, metavar=("GRASPS", "MESHES"), help="a DexGraspNet folder (trusted)")
    p.add_argument("--objects", type=int, default=0, help="demo objects as well (default: %(default)s)")
    p.add_argument("--sources", type=int, default=40, help="right-hand sources an object (default: %(default)s)")
    return p


def check_job_args(p: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """One line and exit code 2 (``p.error``) for a job with nothing to run or no sources."""
    if not a.dexgraspnet and a.objects < 1:
        p.error("nothing to run: give --dexgraspnet GRASPS MESHES and/or --objects N")
    if a.sources < 1:
        p.error(f"--sources must be positive, got {a.sources}")


def _same_grasps(a: Path, b: Path) -> tuple[int, int]:
    """(objects whose grasp files are byte-identical in datasets a and b, objects in a)."""
    files = sorted((a / "grasps").glob("*.npz"))
    return sum((b / "grasps" / f.name).is_file() and f.read_bytes() == (b / "grasps" / f.name).read_bytes()
               for f in files), len(files)


def _warp_pool_high(wp, device: str) -> float:
    """Warp's memory-pool high-water mark on ``device`` (MiB, process-wide), or nan where there is no pool."""
    try:
        return wp.get_mempool_used_mem_high(device) / 2**20 if wp.is_mempool_enabled(device) else float("nan")
    except (RuntimeError, ValueError, AttributeError):
        return float("nan")


def run_job(sources, cfg: SymOptConfig, device: str, stream_objects: int, out: Path, sync_every: int = 8) -> list[dict]:
    """The end-to-end job on every source, per object (baseline) and as one stream (a host sync every step,
    then every ``sync_every`` steps), in this process."""
    import warp as wp

    from dhagrasp_warp.symopt import run_symopt

    cuda = device.startswith("cuda")
    run_symopt(sources[:1], out / f"warm-{device}", replace(cfg, max_sources=2, max_steps=2), device,
               progress=False)  # kernel compilation, not timed
    rows = []
    k_all = stream_objects or len(sources)
    runs = [(1, 1, "per object"), (k_all, 1, "stream")] + ([(k_all, sync_every, f"stream sync/{sync_every}")]
                                                           if sync_every > 1 else [])
    for k, sync, label in runs:
        folder = out / f"{device.replace(':', '')}-{k}-{sync}"
        if cuda:
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        report = run_symopt(sources, folder, cfg, device, progress=False, stream_objects=k, sync_every=sync)
        if cuda:
            torch.cuda.synchronize()
        dt = time.perf_counter() - t0
        t = report.totals
        rows.append(dict(device=device, mode=f"{label} (K={k})", objects=len(report.objects), proposals=t["proposals"],
                         optimised=t["optimised"], kept=t["kept"], seconds=dt, rate=t["proposals"] / dt,
                         mem=torch.cuda.max_memory_allocated() / 2**20 if cuda else float("nan"),
                         warp_mem=_warp_pool_high(wp, device) if cuda else float("nan"),
                         folder=folder))
    for r in rows[1:]:
        same, n = _same_grasps(rows[0]["folder"], r["folder"])
        r["same"] = f"{same}/{n}"
        r["base"] = rows[0]
    return rows


def job_main(a, name: str):
    sources = job_sources(a.dexgraspnet, a.objects)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(a.out) if a.out else Path(tmp)
        for device in a.device:
            cfg = SymOptConfig(max_steps=a.max_steps, batch_size=a.batch_size, hand_points=a.hand_points,
                               max_sources=a.cpu_sources if device == "cpu" else a.sources)
            rows += run_job(sources, cfg, device, a.stream_objects, out, a.sync_every)
    print(f"\nSymOpt end to end, files to dataset ({name}; {len(sources)} objects: "
          f"{'DexGraspNet folder + ' if a.dexgraspnet else ''}{min(a.objects, 27)} demo; hand points {a.hand_points}, "
          f"max steps {a.max_steps}, batch {a.batch_size}, full check and squeeze on)")
    head = f"{'device':8} {'mode':22} {'obj':>4} {'proposals':>9} {'optim':>7} {'kept':>7} {'s':>8} {'prop/s':>9} " \
           f"{'torch MiB':>9} {'warp MiB':>9} {'same npz':>8}"
    print(head + "\n" + "-" * len(head))
    for r in rows:
        print(f"{r['device']:8} {r['mode']:22} {r['objects']:4d} {r['proposals']:9d} {r['optimised']:7d} "
              f"{r['kept']:7d} "
              f"{r['seconds']:8.1f} {r['rate']:9.1f} {r['mem']:9.0f} {r['warp_mem']:9.0f} {r.get('same', ''):>8}")
    for stream in (r for r in rows if "base" in r):
        base = stream["base"]
        diff = abs(stream["kept"] - base["kept"]) / max(base["kept"], 1)
        print(f"{base['device']}: {stream['mode']} {stream['rate'] / base['rate']:.2f}x the per-object path; kept pairs differ by "
              f"{100 * diff:.2f} % (GPU atomics may change last bits; on the CPU the files are byte-identical)")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", nargs="+", default=["cpu"])
    p.add_argument("--objects", type=int, help="demo objects (default: 3; with --job 2)")
    p.add_argument("--sources", type=int, help="source grasps per object on GPUs (default: 200; with --job 100)")
    p.add_argument("--cpu-sources", type=int, help="source grasps per object on the CPU (default: 24; with --job 3)")
    p.add_argument("--max-steps", type=int, default=SymOptConfig.max_steps)
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--hand-points", type=int, default=SymOptConfig.hand_points)
    p.add_argument("--dexgraspnet", nargs=2, metavar=("GRASPS", "MESHES"),
                   help="use a DexGraspNet folder instead (with --job: as well as the demo objects)")
    p.add_argument("--job", action="store_true",
                   help="the real job end to end, files to dataset: per-object baseline and the stream (see above)")
    p.add_argument("--stream-objects", type=int, default=0, help="with --job: objects per stream (default: all)")
    p.add_argument("--sync-every", type=int, default=8,
                   help="with --job: also the stream with a host sync every N steps (default: %(default)s; 1: not)")
    p.add_argument("--out", help="with --job: keep the datasets in this folder (default: a temporary one)")
    p.add_argument("--no-grids-baseline", action="store_true",
                   help="also time each device with E_phh's distance grids off (the kernels' baseline)")
    a = p.parse_args()
    name = torch.cuda.get_device_name() if torch.cuda.is_available() else "no GPU"
    for key, default, job_default in (("objects", 3, 2), ("sources", 200, 100), ("cpu_sources", 24, 3)):
        if getattr(a, key) is None:
            setattr(a, key, job_default if a.job else default)
    if a.job:
        return job_main(a, name)
    cfg = SymOptConfig(max_steps=a.max_steps, batch_size=a.batch_size, hand_points=a.hand_points)
    rows = []
    for device in a.device:
        n = a.cpu_sources if device == "cpu" else a.sources
        inputs = (dexgraspnet_inputs(*a.dexgraspnet, a.objects, n) if a.dexgraspnet
                  else demo_inputs(a.objects, n, seed=0, cfg=cfg))
        rows += run(inputs, cfg, device)
        if a.no_grids_baseline:
            rows += run(inputs, cfg, device, grids=False)
    print(f"\nSymOpt benchmark ({name}; hand points {cfg.hand_points}, max steps {cfg.max_steps}, "
          f"batch {cfg.batch_size})")
    head = f"{'device':16} {'object':34} {'src':>5} {'proposals':>9} {'discard':>7} {'optim':>6} {'kept':>6} " \
           f"{'steps':>6} {'s':>7} {'prop/s':>9} {'MiB':>7}"
    print(head + "\n" + "-" * len(head))
    for r in rows:
        print(f"{r['device']:16} {r['object']:34} {r['sources']:5d} {r['proposals']:9d} {r['discarded']:7d} "
              f"{r['optimised']:6d} {r['kept']:6d} {r['mean_steps']:6.1f} {r['seconds']:7.2f} {r['rate']:9.1f} "
              f"{r['mem']:7.0f}")
    labels = list(dict.fromkeys(r["device"] for r in rows))
    per_device = {d: sum(r["proposals"] for r in rows if r["device"] == d) /
                  sum(r["seconds"] for r in rows if r["device"] == d) for d in labels}
    for d, rate in per_device.items():
        print(f"{d}: {rate:.0f} proposals/s overall ({rate / per_device[labels[0]]:.2f}x {labels[0]})")


if __name__ == "__main__":
    main()

"""SymOpt's step cap (``--max-steps``): what each cap costs in kept pairs and gains in time, the first cap the
baseline, all in one process.

A pair that has not reached the depth threshold after ``max_steps`` Adam steps is discarded. Pairs that never get
there run to the cap, so the cap sets much of the optimisation's work (and, on a GPU, the length of a run whose
batch never fills). Runs the real job end to end (``run_symopt``: files to dataset, full check, contact rule,
balance, squeeze) on the DexGraspNet folder (``--dexgraspnet GRASPS MESHES``, pickled files, read as trusted)
and the first ``--objects`` demo objects, as one stream, once per cap, after an untimed warm-up that keeps pairs
(every stage compiled); prints per cap the proposals, kept pairs, wall and optimisation seconds, proposals and kept
pairs a second, the ratios to the first cap, and the seconds of each pipeline stage; ``--plot PNG`` draws kept pairs and kept pairs a second against the cap.

    python benchmarks/bench_max_steps.py --dexgraspnet DATASET MESHDATA --sources 40 --caps 200,140,100,60
    python benchmarks/bench_max_steps.py --device cuda --dexgraspnet DATASET MESHDATA --sources 130 --plot cap.png
    python benchmarks/bench_max_steps.py --dexgraspnet DATASET MESHDATA --field refine_steps --caps 50,25,12
    python benchmarks/bench_max_steps.py --dexgraspnet DATASET MESHDATA --field stall_steps --caps 0,80,60,40

``--field NAME`` sweeps another integer setting of SymOptConfig the same way (e.g. ``refine_steps``, the Adam
steps of each refinement round of the full check, or ``stall_steps``, the stall test, 0 off), ``--caps`` then
giving its values.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_symopt import check_job_args, job_parser, job_sources  # noqa: E402
from plot_steps import save_figure, two_axis_figure  # noqa: E402

from dhagrasp_warp.symopt import SymOptConfig  # noqa: E402


def _caps(text: str) -> list[int]:
    try:
        caps = [int(c) for c in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--caps: integers, got {text!r}") from None
    if not caps or min(caps) < 0:
        raise argparse.ArgumentTypeError(f"--caps: step counts >= 0, got {text!r}")
    return caps


def sweep(sources, cfg: SymOptConfig, caps: list[int], device: str, out: Path, field: str = "max_steps",
          workers: int = 1, sync_every: int = 1) -> list[dict]:
    """The job at every value ``caps`` of the setting ``field`` (one stream of all objects), its figures per value;
    ``workers``: processes for the balance, ``sync_every``: the stream's host syncs, as the CLI's options."""
    from dhagrasp_warp.symopt import run_symopt

    # the warm-up keeps pairs, so that every stage's kernels (full check, balance, squeeze) compile before the timed runs
    run_symopt(sources[:1], out / "warm", replace(cfg, max_sources=10, **{field: caps[0]}), device, progress=False,
               workers=workers)
    rows = []
    for i, cap in enumerate(caps):   # a folder a row: a value given twice (the baseline again) runs again
        t0 = time.perf_counter()
        report = run_symopt(sources, out / f"row-{i}-{cap}", replace(cfg, **{field: cap}), device, progress=False,
                            stream_objects=len(sources), workers=workers, sync_every=sync_every)
        seconds = time.perf_counter() - t0
        stages = {}
        for o in report.objects:
            for name, s in o.get("stage_seconds", {}).items():
                stages[name] = stages.get(name, 0.0) + s
        t = report.totals
        rows.append(dict(cap=cap, proposals=t["proposals"], optimised=t["optimised"], kept=t["kept"],
                         seconds=seconds, optimise=stages.get("optimise", 0.0), stages=stages,
                         rate=t["proposals"] / seconds, kept_rate=t["kept"] / seconds))
    return rows


def plot(rows: list[dict], path: str, title: str, name: str = "--max-steps") -> None:
    rows = sorted(rows, key=lambda r: r["cap"])
    label = "--max-steps (Adam steps at most a pair)" if name == "--max-steps" else name
    heading = "SymOpt's step cap" if name == "--max-steps" else f"SymOpt's {name}"
    fig, _, twin = two_axis_figure([r["cap"] for r in rows], [r["kept"] for r in rows], [r["kept_rate"] for r in rows],
                                   label, "kept pairs", "kept pairs a second (end to end)", f"{heading}: {title}")
    twin.set_ylim(0, max(max(r["kept_rate"] for r in rows) * 1.15, 1e-3))
    save_figure(fig, path)


def main(argv=None) -> None:
    p = job_parser(__doc__.split("\n")[0])
    p.add_argument("--caps", type=_caps, default=[200, 140, 100, 60],
                   help="step caps (values of --field), the first the baseline (default: 200,140,100,60)")
    p.add_argument("--field", default="max_steps",
                   help="the integer SymOptConfig setting swept (default: %(default)s, the step cap)")
    p.add_argument("--workers", type=int, help="processes for the balance (default: the usable cores, as the CLI's)")
    p.add_argument("--sync-every", type=int, help="steps between the stream's host syncs (default: the CLI's)")
    p.add_argument("--plot", metavar="PNG", help="draw kept pairs and kept pairs a second against the cap")
    p.add_argument("--title", default="", help="the machine and date, for the plot's title")
    a = p.parse_args(argv)
    check_job_args(p, a)
    if a.workers is None:
        from dhagrasp_warp.pool import usable_cores
        a.workers = usable_cores()
    if a.sync_every is None:
        from dhagrasp_warp.symopt.__main__ import SYNC_EVERY_CUDA
        a.sync_every = SYNC_EVERY_CUDA if a.device.startswith("cuda") else 1
    if a.workers < 1 or a.sync_every < 1:
        p.error(f"--workers and --sync-every must be positive, got {a.workers}, {a.sync_every}")
    if not isinstance(getattr(SymOptConfig, a.field, None), int) or isinstance(getattr(SymOptConfig, a.field), bool):
        p.error(f"--field {a.field}: not an integer setting of SymOptConfig")
    cfg = SymOptConfig(max_sources=a.sources)
    for v in a.caps:   # each value a valid setting (e.g. --max-steps at least 1, --stall-steps 0: off) before any work
        try:
            replace(cfg, **{a.field: v})
        except ValueError as e:
            p.error(f"--caps {v}: {e}")
    sources = job_sources(a.dexgraspnet, a.objects)
    with tempfile.TemporaryDirectory() as tmp:
        rows = sweep(sources, cfg, a.caps, a.device, Path(tmp), a.field, a.workers, a.sync_every)
    base, name = rows[0], "--" + a.field.replace("_", "-")
    print(f"\nSymOpt's {name} on {a.device}, {len(sources)} objects, {a.sources} sources an object, one stream "
          f"(the real job end to end; baseline: {name} {base['cap']})")
    print(f"| {name} | proposals | optimised | kept | kept vs baseline | s | optimise s | proposals/s | kept/s | "
          "kept/s vs baseline |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['cap']} | {r['proposals']} | {r['optimised']} | {r['kept']} | "
              f"{100 * r['kept'] / max(base['kept'], 1):.1f} % | {r['seconds']:.1f} | {r['optimise']:.1f} | "
              f"{r['rate']:.2f} | {r['kept_rate']:.3f} | {r['kept_rate'] / max(base['kept_rate'], 1e-12):.2f}x |")
    names = list(dict.fromkeys(n for r in rows for n in r["stages"]))
    print("\nseconds by stage (summed over the objects; the stream's stages of several objects may overlap)")
    print(f"| {name} | " + " | ".join(names) + " |\n|---:|" + "---:|" * len(names))
    for r in rows:
        print(f"| {r['cap']} | " + " | ".join(f"{r['stages'].get(n, 0.0):.1f}" for n in names) + " |")
    if a.plot:
        plot(rows, a.plot, a.title or a.device, name)
        print(f"wrote {a.plot}")


if __name__ == "__main__":
    main()

"""SymOpt's full check and its refinement rounds under two settings, in one process, end to end on the same
sources (the stream of ``symopt_objects``, as the CLI runs it): by default with E_poh (the object's vertices and
edge samples pushed out of the hands, the default) and without it (``refine_object_spacing=0``: hand points only,
the baseline); ``--baseline`` / ``--new`` set other SymOptConfig fields (KEY=VALUE) for either run. Not a test:

    python benchmarks/bench_refine.py                                   # the built-in demo set, 10 sources
    python benchmarks/bench_refine.py --grasps SEEDS --codes demo-headphones-015 demo-pistol-012
    python benchmarks/bench_refine.py --dexgraspnet DATASET MESHDATA --sources 24 --device cuda
    python benchmarks/bench_refine.py --baseline refine_steps=200 --new refine_steps=50   # the round's step cap

Prints per object the pairs failing the first full check, still failing after each refinement round, failing the
contact rule afterwards and the balance, the kept pairs, the seconds of the full check's dense passes and of its
refinement rounds; then the totals, the ratio of wall times, and how many kept pairs the two runs share (the pairs
that pass the first check are the same poses in both: the refinement moves only the others).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.symopt import SymOptConfig, dataset_sources, demo_sources, dexgraspnet_sources, symopt_objects


def count_keys(outs) -> list:
    """The counts' columns: the first check, each refinement round's failures (as many rounds as either run had),
    then the contact rule, the balance and the kept pairs."""
    rounds = sorted({int(key.rsplit("_", 1)[1]) for out in outs for o in out for key in o[1]
                     if key.startswith("failed_full_after_")})
    return (["failed_full_first"] + [f"failed_full_after_{n}" for n in rounds]
            + ["failed_contact", "failed_balance", "kept"])


def sources(a) -> list:
    from dhagrasp_warp.hand import ShadowHand

    if a.dexgraspnet:
        found = dexgraspnet_sources(*a.dexgraspnet, True, ShadowHand("right"), a.codes)
    elif a.grasps:
        found = dataset_sources(a.grasps, a.codes)
    else:
        found = demo_sources(a.codes)
    return found[:a.objects]


def overrides(pairs: list[str]) -> dict:
    """KEY=VALUE strings -> SymOptConfig fields, each value of its field's default's type (a tuple's items
    comma-separated: ``refine_points=1024,4096,16384``)."""
    out, defaults = {}, SymOptConfig()
    for pair in pairs:
        key, _, value = pair.partition("=")
        if not hasattr(defaults, key):
            raise SystemExit(f"bench_refine: no SymOptConfig field {key!r}")
        default = getattr(defaults, key)
        try:
            if isinstance(default, bool):
                out[key] = value.lower() in ("1", "true", "yes")
            elif isinstance(default, tuple):
                out[key] = tuple(type(default[0])(v) for v in value.split(","))
            else:
                out[key] = type(default)(value)
        except ValueError:
            raise SystemExit(f"bench_refine: {key}={value!r} is not of its field's type") from None
    return out


def run(inputs, hands, cfg, device):
    t0 = time.perf_counter()
    out = symopt_objects(inputs, hands, cfg, device)
    return out, time.perf_counter() - t0


def pair_ids(arrays) -> set:
    return {(int(r), int(l), float(s))
            for r, l, s in zip(arrays["right_source"], arrays["left_source"], arrays["scale"])}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--dexgraspnet", nargs=2, metavar=("DATASET", "MESHDATA"), help="a DexGraspNet folder's objects")
    p.add_argument("--grasps", help="a dataset folder of right-hand grasps (seed's output)")
    p.add_argument("--codes", nargs="+", help="only these object codes")
    p.add_argument("--objects", type=int, default=9, help="at most this many objects (default: %(default)s)")
    p.add_argument("--sources", type=int, default=10, help="source grasps an object (default: %(default)s)")
    p.add_argument("--batch-size", type=int, default=SymOptConfig.batch_size)
    p.add_argument("--lambda-poh", type=float, default=SymOptConfig.lambda_poh, help="weight of E_poh")
    p.add_argument("--refine-object-spacing", type=float, default=SymOptConfig.refine_object_spacing,
                   help="E_poh's point spacing (m) of the run with E_poh")
    p.add_argument("--baseline", nargs="+", default=["refine_object_spacing=0"], metavar="KEY=VALUE",
                   help="the baseline run's SymOptConfig fields (default: %(default)s)")
    p.add_argument("--new", nargs="*", default=[], metavar="KEY=VALUE", help="the other run's fields (default: none)")
    a = p.parse_args()
    cfg = SymOptConfig(max_sources=a.sources, batch_size=a.batch_size, lambda_poh=a.lambda_poh,
                       refine_object_spacing=a.refine_object_spacing)
    hands = DualHands.build(cfg.hand_points, a.device, cfg.seed)
    srcs = sources(a)
    inputs = [s.load() for s in srcs]
    names = (" ".join(a.baseline), " ".join(a.new) or "defaults")
    configs = ((names[0], replace(cfg, **overrides(a.baseline))), (names[1], replace(cfg, **overrides(a.new))))
    for _, c in configs:   # warm-up (kernel compiles and loads), untimed: the first object, 3 sources
        symopt_objects([(inputs[0][0], inputs[0][1][:3], inputs[0][2][:3])], hands, replace(c, max_sources=3), a.device)
    runs = {}
    for name, c in configs:
        runs[name] = run(inputs, hands, c, a.device)
    keys = count_keys([out for out, _ in runs.values()])
    print(f"{len(srcs)} objects, {a.sources} sources each, {a.device}")
    print("| object | run | " + " | ".join(keys) + " | full check s | refinement s |")
    print("| --- | --- |" + " ---: |" * (len(keys) + 2))
    for k, s in enumerate(srcs):
        for name, (out, _) in runs.items():
            counts = out[k][1]
            cells = [str(counts.get(key, "")) for key in keys]
            full, refined = (counts["stage_seconds"].get(key, 0) for key in ("full check", "refinement"))
            print(f"| {s.code} | {name} | " + " | ".join(cells) + f" | {full:.1f} | {refined:.1f} |")
    (base, t_base), (new, t_new) = runs.values()
    for name, (out, t) in runs.items():
        kept = sum(o[1]["kept"] for o in out)
        proposals = sum(o[1]["proposals"] for o in out)
        full, refined = (sum(o[1]["stage_seconds"].get(key, 0) for o in out) for key in ("full check", "refinement"))
        print(f"{name}: {kept} kept of {proposals} proposals, {t:.1f} s wall ({proposals / t:.2f} proposals/s), "
              f"full check {full:.1f} s (its dense passes) + refinement {refined:.1f} s")
    shared = sum(len(pair_ids(b[0]) & pair_ids(n[0])) for b, n in zip(base, new))
    print(f"ratio ({names[0]} / {names[1]}) of wall times: {t_base / t_new:.2f}x; kept pairs in both: {shared}")


if __name__ == "__main__":
    main()

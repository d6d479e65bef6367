"""SymOpt as a stream of pairs over many objects (continuous batching).

The per-object path optimises each object's pairs in batches of their own
(:func:`~dhagrasp_warp.symopt.core.symopt_object`): a real object has a few hundred pairs, so its batches
are small, and a batch runs until its slowest pair stops while the others sit frozen. Here the pairs of
any number of objects are work items of one fixed-size batch: a pair that finishes (kept by the early
stop, or at ``max_steps``) leaves, and the next waiting pair, of any object, takes its row at once. One
:class:`~dhagrasp_warp.energies.MeshSDFSet` evaluates every row against its own object in one launch.

Each row carries its pair's own Adam state (moments and step count, :class:`~dhagrasp_warp.symopt.adam.RowAdam`),
and a pair's energy depends only on its own poses, scale and object, so a pair's trajectory does not depend
on its row, its batch-mates or when it entered: on the CPU the results are bit-identical to the per-object
path (tests/test_stream.py). The per-object steps before (source filter, mirror plane) and after (contact
rule, full-geometry acceptance, balance, measurements, squeeze poses) stay per object, but for the scoring (one
batched pass) and the full check's refinement rounds (the failing pairs of every object in one stream).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch

from ..dual_hands import DualHands
from ..energies import MeshSDFSet
from ..pose import LEFT, LEFT_JOINTS, POSE_DIM, RIGHT, RIGHT_JOINTS
from .adam import RowAdam
from .core import (NO_POINTS, ObjectWork, PairEnergy, SymOptConfig, count_optimised, empty_arrays, finish_works,
                   kept_arrays, normalise_pose, prepare_object, score_works, share_seconds, stall_stop,
                   trajectory_rows)


def optimise_stream(energy: PairEnergy, right_pose: torch.Tensor, left_pose: torch.Tensor, scale: torch.Tensor,
                    object_index: torch.Tensor | None, cfg: SymOptConfig, tick=None, record_every: int = 0,
                    record: np.ndarray | None = None, sync_every: int = 1) -> dict:
    """Adam on E of each pair (poses (P, 31), object scales (P,), objects (P,) of ``energy.sdf`` when it is a
    :class:`~dhagrasp_warp.energies.MeshSDFSet`, else None) with the per-pair early stop, through one batch of
    ``cfg.batch_size`` rows that finished pairs leave and waiting pairs (in order) enter. Returns numpy arrays
    in the pairs' order, as :func:`~dhagrasp_warp.symopt.core.optimise_pairs` does (``kept``, poses, ``steps``,
    initial and final terms). ``tick(n)`` is told of pairs as they finish. ``record_every=k`` > 0 with
    ``record`` (P,) bool: also ``frames``, {pair: (F, 62) numpy}, each recorded pair's poses after 0, k, 2k, ...
    updates (as long as it ran), then its final poses.

    ``sync_every=K``: the host learns which rows stopped (and refills them) once every K steps; in between,
    a stopped row stays in the batch, masked (measured, never moved), so those K steps make no host round
    trip. The results do not depend on K (a pair's trajectory is its own); K > 1 trades idle rows for
    fewer syncs, which pays on a GPU, not on the CPU (where recording frames also syncs every step).
    """
    if sync_every < 1:
        raise ValueError(f"sync_every must be at least 1, got {sync_every}")
    tick = tick or (lambda n: None)
    dev = right_pose.device
    P, R = len(right_pose), min(cfg.batch_size, len(right_pose))
    start = torch.cat((right_pose, left_pose), 1).detach()
    state = _StreamState(
        x=torch.zeros(R, 2 * POSE_DIM, device=dev),          # each row's current poses, moments and update count
        m=torch.zeros(R, 2 * POSE_DIM, device=dev), v=torch.zeros(R, 2 * POSE_DIM, device=dev),
        count=torch.zeros(R, dtype=torch.int64, device=dev),
        best=torch.zeros(R, device=dev), best_at=torch.zeros(R, dtype=torch.int64, device=dev),   # stall test
        final=torch.zeros(P, 2 * POSE_DIM, device=dev),       # each pair's poses, terms and steps when it finished
        terms=torch.zeros(4, P, device=dev),                  # e_phh, e_pho, depth_hh, depth_ho
        init=torch.zeros(2, P, device=dev), steps=torch.zeros(P, dtype=torch.int64, device=dev))
    frames = {int(b): [] for b in np.flatnonzero(record)} if record_every > 0 and record is not None else {}
    stepper = _Stepper(energy, cfg, scale, object_index, frames, record_every)
    item = np.full(R, -1, np.int64)                        # the pair in each row (-1: free), on the host
    objects = None if object_index is None else object_index.cpu().numpy()
    waiting = 0
    while True:
        free = np.flatnonzero(item < 0)[:P - waiting]
        if len(free):                                      # waiting pairs take the free rows
            rows = torch.as_tensor(free, device=dev)
            new = torch.arange(waiting, waiting + len(free), device=dev)
            state.x[rows], state.m[rows], state.v[rows], state.count[rows] = start[new], 0.0, 0.0, 0
            state.best[rows], state.best_at[rows] = float("inf"), 0
            item[free] = np.arange(waiting, waiting + len(free))
            waiting += len(free)
        occupied = np.flatnonzero(item >= 0)
        if len(occupied) == 0:
            break
        if objects is not None:                            # rows grouped by object: coherent mesh queries
            occupied = occupied[np.argsort(objects[item[occupied]], kind="stable")]
        rows = torch.as_tensor(occupied, device=dev)
        pairs = torch.as_tensor(item[occupied], device=dev)
        live = torch.ones(len(occupied), dtype=torch.bool, device=dev)
        for _ in range(sync_every):
            live = stepper.step(state, rows, pairs, live, occupied, item)
        stopped = ~live.cpu().numpy()                      # the host sync: who stopped in these K steps
        item[occupied[stopped]] = -1
        tick(int(stopped.sum()))
    kept = (state.terms[2] <= cfg.depth_threshold) & (state.terms[3] <= cfg.depth_threshold)
    terms, init = state.terms, state.init
    out = {
        "right_pose": normalise_pose(state.final[:, RIGHT]), "left_pose": normalise_pose(state.final[:, LEFT]),
        "kept": kept, "steps": state.steps, "e_phh_init": init[0], "e_pho_init": init[1], "e_phh": terms[0],
        "e_pho": terms[1], "depth_hh": terms[2], "depth_ho": terms[3],
    }
    out = {k: val.cpu().numpy() for k, val in out.items()}
    if frames:
        out["frames"] = {b: torch.stack(f).cpu().numpy() for b, f in frames.items()}
    return out


@dataclass
class _StreamState:
    """What changes during a stream: per row (R) the poses ``x`` (right, left), Adam moments and update
    count, and the stall test's lowest depth and its count (:func:`~dhagrasp_warp.symopt.core.stall_stop`);
    per pair (P) its final poses, terms (``terms``: e_phh, e_pho, depth_hh, depth_ho; ``init``:
    e_phh, e_pho at its first evaluation) and steps."""

    x: torch.Tensor
    m: torch.Tensor
    v: torch.Tensor
    count: torch.Tensor
    best: torch.Tensor
    best_at: torch.Tensor
    final: torch.Tensor
    terms: torch.Tensor
    init: torch.Tensor
    steps: torch.Tensor


class _Stepper:
    """One masked step of the stream's batch: measure every occupied row, record the pairs that stop, update
    the rows still live (Adam, then the joints projected onto their limits); no host sync unless frames are
    recorded."""

    def __init__(self, energy: PairEnergy, cfg: SymOptConfig, scale: torch.Tensor, object_index, frames: dict,
                 record_every: int):
        self.energy, self.cfg, self.scale, self.object_index = energy, cfg, scale, object_index
        self.frames, self.record_every = frames, record_every
        self.adam = RowAdam(cfg.lr, cfg.max_steps, scale.device)
        self.lo, self.hi = energy.hands.right.joint_lower, energy.hands.right.joint_upper

    def step(self, s: _StreamState, rows: torch.Tensor, pairs: torch.Tensor, live: torch.Tensor,
             occupied: np.ndarray, item: np.ndarray) -> torch.Tensor:
        """Rows ``rows`` (pairs ``pairs``), of which ``live`` still run -> the rows live after this step."""
        cfg = self.cfg
        r = s.x[rows, RIGHT].requires_grad_(True)          # as optimise_pairs indexes its rows
        l = s.x[rows, LEFT].requires_grad_(True)
        obj = None if self.object_index is None else self.object_index[pairs]
        e, e_phh, e_pho, d_hh, d_ho, done = self.energy.terms(r, l, self.scale[pairs], obj)
        now = torch.stack((e_phh, e_pho, d_hh, d_ho)).detach()
        c = s.count[rows]
        stop = done | (c >= cfg.max_steps)
        if cfg.stall_steps:
            best, best_at = s.best[rows], s.best_at[rows]
            stop |= stall_stop(torch.maximum(d_hh, d_ho).detach(), c, best, best_at, cfg.stall_steps)
            s.best[rows] = torch.where(live, best, s.best[rows])   # rows not live keep theirs (measured, never moved)
            s.best_at[rows] = torch.where(live, best_at, s.best_at[rows])
        newly = live & stop                                # a pair that stops is kept as it was measured
        if self.frames:                                    # recorded pairs: poses after 0, k, 2k, ... updates
            lv, cc = live.cpu().numpy(), c.cpu().numpy()
            _keep_frames(self.frames, s.x, occupied, item, np.flatnonzero(lv & (cc % self.record_every == 0)))
        s.init[:, pairs] = torch.where(live & (c == 0), now[:2], s.init[:, pairs])
        s.terms[:, pairs] = torch.where(newly, now, s.terms[:, pairs])
        s.final[pairs] = torch.where(newly[:, None], s.x[rows], s.final[pairs])
        s.steps[pairs] = torch.where(newly, c, s.steps[pairs])
        if self.frames:                                    # ... and the final poses
            _keep_frames(self.frames, s.x, occupied, item, np.flatnonzero(newly.cpu().numpy()))
        live = live & ~stop
        (e * live).sum().backward()
        with torch.no_grad():
            grad = torch.cat((r.grad, l.grad), 1)
            xs, ms, vs = s.x[rows], s.m[rows], s.v[rows]
            cs = c + 1
            self.adam.step(xs, grad, ms, vs, cs.clamp_max(cfg.max_steps))   # rows not live: computed, not kept
            xs[:, RIGHT_JOINTS].clamp_(self.lo, self.hi)   # joints projected onto their limits
            xs[:, LEFT_JOINTS].clamp_(self.lo, self.hi)
            keep = live[:, None]
            s.x[rows] = torch.where(keep, xs, s.x[rows])
            s.m[rows] = torch.where(keep, ms, s.m[rows])
            s.v[rows] = torch.where(keep, vs, s.v[rows])
            s.count[rows] = torch.where(live, cs, c)
        return live


def _keep_frames(frames: dict, x: torch.Tensor, occupied: np.ndarray, item: np.ndarray, ks: np.ndarray) -> None:
    """Append the poses of rows ``occupied[ks]`` to the frames of the recorded pairs among them."""
    for k in ks:
        if int(item[occupied[k]]) in frames:
            frames[int(item[occupied[k]])].append(x[occupied[k]].detach().clone())


def _trajectory(frames: list, steps: np.ndarray, sources: np.ndarray, every: int, last: int) -> dict:
    """The per-object path's recorded trajectory (``trajectory_right``, ``trajectory_left`` (T, K, 31),
    ``sources`` (2, K)) of K pairs from their frames (:func:`optimise_stream`: poses after 0, every, ...
    updates, then the final pose) and steps (K,): frames at steps 0, every, ... up to ``last`` (the step the
    per-object path's first batch stops at) and at ``last`` itself, each pair frozen once it stopped."""
    times = list(range(0, last + 1, every)) + ([last] if last % every else [])
    traj = torch.stack([torch.as_tensor(np.stack([
        f[t // every] if t <= n and t % every == 0 else f[-1] for f, n in zip(frames, steps)])) for t in times])
    return {"trajectory_right": torch.stack([normalise_pose(f[:, RIGHT]) for f in traj]).numpy(),
            "trajectory_left": torch.stack([normalise_pose(f[:, LEFT]) for f in traj]).numpy(), "sources": sources}


def optimise_works(works: list[ObjectWork], cfg: SymOptConfig, tick=None,
                   record: tuple[int, int] = (0, 0), sync_every: int = 1) -> list[tuple[dict, dict]]:
    """The optimisation of several prepared objects' pairs as one stream (:func:`optimise_stream`), their
    rows interleaved by object so that the batch mixes objects from the start; per object the kept pairs'
    arrays, as the per-object path gives them (``counts["optimised"]`` filled in), and with ``record =
    (every, K)`` the per-object path's trajectory of its first K pairs (else {}). ``sync_every``: as
    :func:`optimise_stream`'s."""
    if not works:
        return []
    t0 = time.perf_counter()
    dev = works[0].rp.device
    sizes = [w.pairs.shape[1] for w in works]
    obj = np.concatenate([np.full(n, k, np.int64) for k, n in enumerate(sizes)])
    local = np.concatenate([np.arange(n) for n in sizes])
    order = np.lexsort((obj, local))                       # round robin over objects, each in its pairs' order
    rp = torch.cat([w.rp[w.pairs[0]] for w in works])[order]
    lp = torch.cat([w.lp[w.pairs[1]] for w in works])[order]
    scale = torch.cat([torch.as_tensor(w.scale[w.pairs[0]], dtype=torch.float32, device=dev) for w in works])[order]
    sdf = MeshSDFSet([w.energy.sdf for w in works], check_finite=False)
    energy = PairEnergy(works[0].energy.hands, sdf, cfg)
    every, n_record = record
    first = min(n_record, cfg.batch_size)                  # the per-object path records within its first batch
    res = optimise_stream(energy, rp, lp, scale, torch.as_tensor(obj[order], device=dev), cfg, tick,
                          record_every=every, record=(local < first)[order], sync_every=sync_every)
    frames = res.pop("frames", {})
    share_seconds(works, "optimise", time.perf_counter() - t0, sizes)
    back = np.empty_like(order)
    back[order] = np.arange(len(order))                    # stream row of each (object, pair)
    out, offset = [], 0
    for w, n in zip(works, sizes):
        rows = back[offset:offset + n]
        mine = {key: val[rows] for key, val in res.items()}
        offset += n
        trajectory = {}
        if every and n:
            k = min(first, n)
            trajectory = _trajectory([frames[r] for r in rows[:k]], mine["steps"][:k], w.pairs[:, :k], every,
                                     int(mine["steps"][:min(cfg.batch_size, n)].max()))
        count_optimised(w.counts, mine, cfg)
        out.append((kept_arrays(mine, w.pairs, w.scale) if n else empty_arrays(), trajectory))
    return out


def refine_stream(hands: DualHands, sdfs: list, parts: list[dict], cfg: SymOptConfig, sync_every: int = 1) -> list[dict]:
    """The full check's refinement (:func:`~dhagrasp_warp.symopt.core.accept_full_many`) of several objects' failing
    pairs as one stream (:func:`optimise_stream` on a :class:`~dhagrasp_warp.energies.MeshSDFSet`): per object
    {right_pose, left_pose, steps}, the same as :func:`~dhagrasp_warp.symopt.core.refine_batches` gives."""
    dev = hands.right.device
    sizes = [len(p["scale"]) for p in parts]
    cat = lambda key: torch.as_tensor(np.concatenate([p[key] for p in parts]), device=dev)  # noqa: E731
    obj = torch.as_tensor(np.repeat(np.arange(len(parts)), sizes), device=dev)
    # E_poh's points per part (a part without them gets padding only: no E_poh, the same values as without it)
    points = [p.get("object_points", NO_POINTS) for p in parts] if any("object_points" in p for p in parts) else None
    energy = PairEnergy(hands, MeshSDFSet(sdfs, check_finite=False), cfg, points)
    res = optimise_stream(energy, cat("right_pose"), cat("left_pose"), cat("scale"), obj, cfg, sync_every=sync_every)
    bounds = np.cumsum([0] + sizes)
    return [{key: res[key][a:b] for key in ("right_pose", "left_pose", "steps")} for a, b in zip(bounds, bounds[1:])]


def symopt_objects(inputs: list[tuple], hands: DualHands, cfg: SymOptConfig, device: str = "cpu",
                   tick=None, bad: tuple = (), record: tuple[int, int] = (0, 0), sync_every: int = 1,
                   workers: int = 1) -> list:
    """SymOpt on several objects at once: ``inputs`` [(obj, right_pose (N, 31), scale (N,))]. Each object is
    prepared on its own, all their pairs are scored in one batched pass and optimised in one stream, and the
    objects are finished together (:func:`~dhagrasp_warp.symopt.core.finish_works`: the full check's refinement
    of all of them in one stream, :func:`refine_stream`; the other steps object by object).
    Returns per object (arrays, counts, mirror plane, seconds, trajectory) with the same arrays, counts and
    (``record = (every, K)``) trajectory as :func:`~dhagrasp_warp.symopt.core.symopt_object`; ``seconds`` is
    its own preparation plus its share (by pairs) of the stream's and the finish's time. An object whose preparation raises one of ``bad`` gets that
    exception in its place and the others go on. ``sync_every``: host syncs of the stream
    (:func:`optimise_stream`; the same results for any value); ``workers``: processes for the balance
    (:func:`~dhagrasp_warp.symopt.core.finish_object`)."""
    out, works, seconds = [None] * len(inputs), [], []
    for k, (obj, right_pose, scale) in enumerate(inputs):
        t0 = time.perf_counter()
        try:
            works.append((k, prepare_object(obj, right_pose, scale, hands, cfg, device, score=False)))
        except bad as e:
            out[k] = e
        seconds.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    score_works([w for _, w in works], cfg)              # all objects' pairs scored in one batched pass
    arrays = optimise_works([w for _, w in works], cfg, tick, record, sync_every)
    finished = finish_works([w for _, w in works], [a for a, _ in arrays], cfg, workers=workers,
                            refine=partial(refine_stream, sync_every=sync_every))   # refined together
    shared = time.perf_counter() - t0
    total = sum(w.pairs.shape[1] for _, w in works)
    for (k, w), a, (_, trajectory) in zip(works, finished, arrays):
        share = shared * w.pairs.shape[1] / total if total else shared / len(works)
        out[k] = (a, w.counts, w.plane, seconds[k] + share, trajectory_rows(trajectory, a))
    return out

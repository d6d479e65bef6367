"""SymOpt: dual-hand grasps from single right-hand grasps (paper Sec. III).

For one object: drop source grasps that sink too deep to repair, find the pseudo-symmetry plane
(:mod:`dhagrasp_warp.mirror`), mirror every right grasp into a left proposal, pair every right with
every left grasp of the same scale, discard pairs whose hands interpenetrate too much, and
optimise the rest of all scales together, in shared batches, with Adam on

    E = lambda_phh E_phh + lambda_pho E_pho                      (paper Eq. 1-3)

with both hands free, joints projected onto their limits after every step, and a per-pair early
stop once no hand point is deeper than ``depth_threshold`` in the object or in the other hand.
E_phh is summed both ways (left points in the right hand and right points in the left hand), so the
output threshold holds for either hand. With ``energy="contact"`` (the default) E also has the capped
fingertip contact term lambda_dis E_dis (DexGraspNet's E_dis), so hands leave the object no farther
than needed; ``energy="paper"`` is the paper's E alone.

Sources are projected onto the joint limits before anything is measured, and a pose is never
changed after it was measured. A pair is kept only if the full-geometry acceptance test passes
(every visual-mesh vertex plus dense edge and face samples of both hands, and the object's vertices
and edge samples; :func:`accept_full`); pairs that pass on the samples but fail it are optimised
further with denser points. With ``contact_rule`` (the default) a pair is kept only if each hand also
holds the object the way a grasp does in the simulator: its thumb and at least one other finger touch
the object, on at least ``min_contact_links`` links, measured on the hand's collision primitives
(:func:`accept_contact`; docs/symopt.md says why), and with ``balance_friction`` (the default, 0.25: half
the validation sweep's lowest friction) only if both hands' contacts can push on the object in equilibrium
at that friction, every contact pushing with at least ``balance_share`` (0.35) of their mean normal force
(:func:`accept_balance`). The
dataset driver is :mod:`dhagrasp_warp.symopt.run`.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from functools import partial

import numpy as np
import torch

from ..collision import link_contact_distance, link_contacts, opposed_contact
from ..dual_hands import DualHands
from ..dense_points import surface_grid
from ..energies import FullGeometryCheck, MeshSDF, MeshSDFSet, row_sum
from ..hand import ShadowHand, mirror_pose
from ..balance import BALANCE_MAX_MU, balance_frictions
from ..mirror import MirrorPlane, find_mirror_plane, surface_centroid
from ..pose import JOINTS, LEFT, LEFT_JOINTS, POSE_DIM, RIGHT, RIGHT_JOINTS, ROT6D, TRANSLATION
from ..rotation import matrix_to_rot6d, rot6d_to_matrix
from ..squeeze import squeeze_pairs
from ..terms import (e_dis_links, e_pen_capsules, e_pho_dis, e_phh_both, e_poh_both, fingertip_gap, object_depth,
                     object_sdf)
from .adam import RowAdam


@dataclass(frozen=True)
class SymOptConfig:
    """Settings of one SymOpt run (lengths in metres)."""

    lambda_phh: float = 1.0
    lambda_pho: float = 1.0
    lr: float = 1e-3                     # Adam step on pose entries (m, rot6d units, rad)
    max_steps: int = 200
    stall_steps: int = 0                 # > 0: a pair whose sampled depth (the larger of depth_hh, depth_ho) has not
                                         # reached a new low in this many steps stops, not kept (0: off; stall_stop)
    depth_threshold: float = 1.5e-3      # keep: max depth of any hand point in the object / other hand
    discard_depth: float = 1.0e-2        # drop pairs whose initial hand-hand depth exceeds this
    source_pen: float = 1e-3             # drop sources with DexGraspNet's E_pen above this (capsules, sum)
    n_object_points: int = 2000          # object surface samples (source filter, mirror plane)
    hand_points: int = 1024              # surface points per hand (E_phh, E_pho)
    batch_size: int = 1024               # pairs per optimisation batch
    seed: int = 0
    max_sources: int | None = None       # use only the first N source grasps of an object
    energy: str = "contact"              # "paper": E = l_phh E_phh + l_pho E_pho (Eq. 1-3); "contact": + l_dis E_dis
    lambda_dis: float = 0.1              # weight of the capped contact term E_dis (energy="contact")
    contact_cap: float = 5.0e-3          # E_dis counts fingertip points at most this far (m) outside the object
    full_check: bool = True              # keep a pair only if the full-geometry acceptance test passes
    full_spacing: float = 5.0e-4         # dense points of the full check: edge step (m), hands and object
    full_face_spacing: float = 2.0e-3    # dense points of the full check: hand face-grid step (m)
    refine_points: tuple = (4096, 16384)  # hand points of the refinement rounds of pairs failing the full check
    refine_margin: float = 0.5           # refinement rounds stop at this fraction of depth_threshold (sampled)
    refine_steps: int = 50               # ... or after this many Adam steps a round (a prefix of the longer run:
                                         # the step size has no schedule; docs/symopt.md, step 6)
    refine_object_spacing: float = 2.0e-3  # refinement rounds add E_poh on the object's vertices and edge samples
                                         # this far apart (m) at its largest scale (0: off, hand points only)
    refine_object_points: int = 32768    # ... at most this many of them (a fixed random subset beyond)
    lambda_poh: float = 0.1              # weight of E_poh in the refinement rounds (1.0 loses contacts: docs/symopt.md)
    squeeze_depth: float = 1.0e-3        # stored squeeze poses push each contact link this far in (0: none)
    contact_rule: bool = True            # keep a pair only if each hand holds with thumb and finger (accept_contact)
    contact_tolerance: float = 2.0e-3    # a link touches when its collision primitives are this close (m)
    min_contact_links: int = 3           # links touching per hand, thumb and one other finger among them
    balance_friction: float = 0.25       # keep a pair only if its contacts balance a squeeze at this friction (0: off)
    balance_share: float = 0.35          # ... every normal force at least this share of their mean (accept_balance)
    hold_contact: bool = False           # the optimisation keeps the contact rule (PairEnergy.terms): E_dis on the
                                         # collision primitives, and a pair stops only once it also meets the rule
    lambda_hold: float = 1.0             # weight of E_dis on the primitives (hold_contact)
    hold_gap: float = 5.0e-4             # ... which pulls each link within contact_cap to this gap (m)
    hold_spacing: tuple = (5.0e-4, 8.0e-3, 4.0e-3)  # primitive samples of the loop (m): capsule axes as the rule's,
                                         # box faces and edges coarser (contact_samples' axis, face, edge steps)

    def __post_init__(self):
        if self.max_steps < 1 or self.refine_steps < 1:
            raise ValueError(f"max_steps and refine_steps must be at least 1, got {self.max_steps}, {self.refine_steps}")
        if self.stall_steps < 0:
            raise ValueError(f"stall_steps must be 0 (off) or positive, got {self.stall_steps}")
        if self.energy not in ("paper", "contact"):
            raise ValueError(f"energy must be 'paper' or 'contact', got {self.energy!r}")

    def to_json(self) -> dict:
        return asdict(self)


class PairEnergy:
    """E_phh, E_pho and the maximum depths of dual-hand proposals against an object at per-pair scales,
    composed of :mod:`dhagrasp_warp.terms` (``e_phh_both``, ``object_depth``, ``e_dis``, ``e_dis_links``).

    ``sdf`` is the object's unit-scale (normalised) mesh; pair b's object is that mesh times scale[b].
    With a :class:`~dhagrasp_warp.energies.MeshSDFSet` of several objects, each call names pair b's
    object (``object_index[b]``), so one batch mixes objects.

    ``object_points`` (the full check's refinement rounds): per object of ``sdf`` its unit-scale points
    (M_k, 3); E then also has lambda_poh E_poh (:func:`~dhagrasp_warp.terms.e_poh_both`, those points in
    either hand) and a pair is done only once none of them is deeper than ``depth_threshold`` in a hand.
    """

    def __init__(self, hands: DualHands, sdf: MeshSDF | MeshSDFSet, cfg: SymOptConfig, object_points=None):
        self.hands, self.sdf, self.cfg = hands, sdf, cfg
        self.object_points = None if object_points is None else padded_points(object_points, hands.right.device)
        self.cols = (hands.collision, hands.left_collision)
        self.samples = [c.contact_samples(*cfg.hold_spacing) for c in self.cols] if cfg.hold_contact else None

    def __call__(self, right_pose: torch.Tensor, left_pose: torch.Tensor, scale: torch.Tensor,
                 object_index: torch.Tensor | None = None):
        """E (Eq. 1-3, plus lambda_dis E_dis with energy="contact"), E_phh, E_pho, depth_hh, depth_ho
        (each (B,)) of pose pairs (B, 31) at object scales (B,) (on objects ``object_index`` (B,) of a
        :class:`~dhagrasp_warp.energies.MeshSDFSet`)."""
        return self.terms(right_pose, left_pose, scale, object_index)[:5]

    def terms(self, right_pose: torch.Tensor, left_pose: torch.Tensor, scale: torch.Tensor,
              object_index: torch.Tensor | None = None):
        """As :meth:`__call__`, plus ``done`` (B,) bool, the optimisation's per-pair stop test: no sampled hand
        point deeper than ``depth_threshold`` and, with ``hold_contact``, each hand meeting the contact rule
        (:func:`~dhagrasp_warp.collision.opposed_contact` on the primitives' ``hold_spacing`` samples; E then also
        has lambda_hold E_dis on the primitives, :func:`~dhagrasp_warp.terms.e_dis_links`)."""
        cfg = self.cfg
        Tr = self.hands.right.link_transforms(right_pose)
        Tl = self.hands.left.link_transforms(left_pose)
        pr, pl = self.hands.posed_points(Tr, Tl)
        e_phh, depth_hh = e_phh_both(self.hands, Tr, Tl, pr, pl)
        if cfg.energy == "contact" and cfg.lambda_dis:   # E_pho's depths and E_dis, each fingertip point queried once
            d_o, dis = e_pho_dis(self.hands, self.sdf, pr, pl, scale, cfg.contact_cap, object_index)
        else:
            d_o, dis = object_depth(self.sdf, torch.cat((pr, pl), 1), scale, object_index), None
        e_pho, depth_ho = row_sum(d_o), d_o.amax(-1)
        energy = cfg.lambda_phh * e_phh + cfg.lambda_pho * e_pho
        if dis is not None:
            energy = energy + cfg.lambda_dis * dis
        done = (depth_hh <= cfg.depth_threshold) & (depth_ho <= cfg.depth_threshold)
        if self.object_points is not None:
            rows = self.object_points[0 if object_index is None else object_index]
            e_poh, depth_oh = e_poh_both(self.hands, Tr, Tl, rows.expand(len(scale), -1, -1) * scale[:, None, None])
            energy = energy + cfg.lambda_poh * e_poh
            done = done & (depth_oh <= cfg.depth_threshold)
        if self.samples is not None:
            for col, smp, T in zip(self.cols, self.samples, (Tr, Tl)):
                d = link_contact_distance(col, smp, lambda p: object_sdf(self.sdf, p, scale, object_index), T)
                energy = energy + cfg.lambda_hold * e_dis_links(d, cfg.hold_gap, cfg.contact_cap)
                done = done & opposed_contact(d.detach(), col.link_parts, cfg.contact_tolerance, cfg.min_contact_links)
        return energy, e_phh, e_pho, depth_hh, depth_ho, done


PAD_POINT = 1.0e3   # unit-scale padding of a shorter point set: far outside every hand (no depth, no query)
NO_POINTS = np.zeros((0, 3), np.float32)   # an object's rows without E_poh among rows with it (padding only)


def padded_points(points: list, device) -> torch.Tensor:
    """Per object its points (M_k, 3) -> one (K, max M_k, 3) float32 tensor, the shorter ones padded with
    :data:`PAD_POINT` (outside every hand at any scale, so they add no depth)."""
    m = max(len(p) for p in points)
    out = np.full((len(points), m, 3), PAD_POINT, np.float32)
    for k, p in enumerate(points):
        out[k, :len(p)] = p
    return torch.as_tensor(out, device=device)


def refine_object_points(obj, max_scale: float, cfg: SymOptConfig) -> np.ndarray | None:
    """The unit-scale object points of E_poh in the refinement rounds (None with ``refine_object_spacing`` 0):
    vertices and edge samples ``refine_object_spacing`` apart at the object's largest scale (the full check's
    kind of point, coarser), at most ``refine_object_points`` of them (a random subset fixed by ``seed``)."""
    if not cfg.refine_object_spacing:
        return None
    points = surface_grid(obj.vertices, obj.faces, cfg.refine_object_spacing / max_scale, interior=False)
    if len(points) > cfg.refine_object_points:
        rng = np.random.default_rng(cfg.seed)
        points = points[np.sort(rng.choice(len(points), cfg.refine_object_points, replace=False))]
    return points.astype(np.float32)


def normalise_pose(pose: torch.Tensor) -> torch.Tensor:
    """Re-orthonormalise the rot6d block of (B, 31) poses."""
    return torch.cat((pose[:, TRANSLATION], matrix_to_rot6d(rot6d_to_matrix(pose[:, ROT6D])), pose[:, JOINTS]), 1)


def stall_stop(depth: torch.Tensor, count: torch.Tensor, best: torch.Tensor, best_at: torch.Tensor,
               stall_steps: int) -> torch.Tensor:
    """The stall test of rows measured after ``count`` (R,) updates with sampled depths ``depth`` (R,) (the larger of
    depth_hh and depth_ho): each row's lowest depth so far ``best`` and the update count it was reached at
    ``best_at`` are updated in place, and rows whose lowest depth is ``stall_steps`` (> 0; the loops call this only
    with the test on) or more updates old are returned True. A pair's own numbers alone decide, so its stop does not
    depend on its batch. Measured on the DexGraspNet sample (docs/performance.md): such pairs rarely reach the
    threshold later, and they are most of the optimisation's work where they run to ``max_steps``."""
    lower = depth < best
    best.copy_(torch.where(lower, depth, best))
    best_at.copy_(torch.where(lower, count, best_at))
    return count - best_at >= stall_steps


def optimise_pairs(energy: PairEnergy, right_pose: torch.Tensor, left_pose: torch.Tensor, scale: torch.Tensor,
                   cfg: SymOptConfig, record_every: int = 0, record_pairs: int = 16) -> dict:
    """Adam on E of each pair (poses (B, 31), object scales (B,)) with a per-pair early stop (paper
    Sec. III-B). Returns numpy arrays.

    Only the pairs still running are evaluated; a pair stops, frozen, at the first step where no
    hand point is deeper than ``depth_threshold`` in the object or the other hand. Adam
    (:class:`~dhagrasp_warp.symopt.adam.RowAdam`, equal to ``torch.optim.Adam`` on the CPU) is
    element-wise and a pair's E depends only on its own poses and scale, so its trajectory does not
    depend on its batch-mates (:func:`~dhagrasp_warp.symopt.stream.optimise_stream` gives the same pairs).

    ``record_every=k`` > 0 also returns ``trajectory_right``/``trajectory_left`` (T, K, 31): the poses
    of the first K = ``record_pairs`` pairs at steps 0, k, 2k, ... and at the last step (left poses
    in the left hand's convention, as stored).
    """
    lo, hi = energy.hands.right.joint_lower, energy.hands.right.joint_upper
    x = torch.cat((right_pose, left_pose), 1).detach().clone().requires_grad_(True)
    adam = RowAdam(cfg.lr, cfg.max_steps, x.device)
    m, v = torch.zeros_like(x, requires_grad=False), torch.zeros_like(x, requires_grad=False)
    B = len(x)
    terms = torch.zeros(4, B, device=x.device)           # e_phh, e_pho, depth_hh, depth_ho at the last evaluation
    init = torch.zeros(2, B, device=x.device)
    steps = torch.zeros(B, dtype=torch.int64, device=x.device)
    active = torch.arange(B, device=x.device)
    best = torch.full((B,), float("inf"), device=x.device)   # the stall test's lowest depth and its step, per pair
    best_at = torch.zeros(B, dtype=torch.int64, device=x.device)
    frames = []
    for step in range(cfg.max_steps + 1):
        if record_every > 0 and step % record_every == 0:
            frames.append(x[:record_pairs].detach().clone())
        e, e_phh, e_pho, d_hh, d_ho, done = energy.terms(x[active, RIGHT], x[active, LEFT], scale[active])
        terms[:, active] = torch.stack((e_phh, e_pho, d_hh, d_ho)).detach()
        if step == 0:
            init[:] = terms[:2]
        running = ~done
        if cfg.stall_steps:
            b, b_at = best[active], best_at[active]
            running &= ~stall_stop(torch.maximum(d_hh, d_ho).detach(), steps[active], b, b_at, cfg.stall_steps)
            best[active], best_at[active] = b, b_at
        if step == cfg.max_steps or not bool(running.any()):
            break
        (e * running).sum().backward()
        active = active[running]
        frozen = x.detach().clone()
        with torch.no_grad():
            adam.step(x, x.grad, m, v, step + 1)                 # every row has made step + 1 updates
            x.grad = None
            x[:, RIGHT_JOINTS].clamp_(lo, hi)                    # joints of the rows that stepped onto their limits,
            x[:, LEFT_JOINTS].clamp_(lo, hi)                   # then frozen rows back exactly as they were measured
            keep = torch.ones(B, dtype=torch.bool, device=x.device)
            keep[active] = False
            x[keep] = frozen[keep]
        steps[active] += 1
    x = x.detach()
    if record_every > 0 and (step % record_every != 0):
        frames.append(x[:record_pairs].clone())
    kept = (terms[2] <= cfg.depth_threshold) & (terms[3] <= cfg.depth_threshold)
    out = {
        "right_pose": normalise_pose(x[:, RIGHT]), "left_pose": normalise_pose(x[:, LEFT]), "kept": kept,
        "steps": steps,
        "e_phh_init": init[0], "e_pho_init": init[1], "e_phh": terms[0], "e_pho": terms[1],
        "depth_hh": terms[2], "depth_ho": terms[3],
    }
    if record_every > 0:
        traj = torch.stack(frames)
        out["trajectory_right"] = torch.stack([normalise_pose(f[:, RIGHT]) for f in traj])
        out["trajectory_left"] = torch.stack([normalise_pose(f[:, LEFT]) for f in traj])
    return {k: v.cpu().numpy() for k, v in out.items()}


def filter_sources(hands: DualHands, object_points: torch.Tensor, right_pose: torch.Tensor, cfg: SymOptConfig):
    """DexGraspNet's own source check: E_pen (object points inside the hand's capsules) < source_pen."""
    T = hands.right.link_transforms(right_pose)
    pen = e_pen_capsules(hands.collision, object_points.expand(len(T), -1, -1), T)
    return (pen < cfg.source_pen).cpu().numpy(), pen.cpu().numpy()


def score_pairs(energy: PairEnergy, right_pose: torch.Tensor, left_pose: torch.Tensor, cfg: SymOptConfig):
    """Initial hand-hand depth of all N x N (right i, left j) pairs, in batches -> (N, N) numpy."""
    return score_groups(energy.hands, [(right_pose, left_pose)], cfg)[0]


def score_groups(hands: DualHands, groups: list[tuple[torch.Tensor, torch.Tensor]], cfg: SymOptConfig) -> list:
    """Initial hand-hand depth of all N_g x N_g (right i, left j) pairs of every group g of poses (N_g, 31),
    e.g. every scale of several objects, in one pass of batches of ``batch_size`` pairs across the groups
    -> [(N_g, N_g) numpy]. A pair's depth depends on its own poses alone, so the batching changes no value."""
    if not groups:
        return []
    with torch.no_grad():
        Tr, Tl, pr, pl, i, j, offset = [], [], [], [], [], [], 0
        for right_pose, left_pose in groups:
            Tr.append(hands.right.link_transforms(right_pose))
            Tl.append(hands.left.link_transforms(left_pose))
            pr.append(hands.right_points(Tr[-1]))
            pl.append(hands.left_points(Tl[-1]))
            n = len(right_pose)
            i.append(offset + np.repeat(np.arange(n), n))
            j.append(offset + np.tile(np.arange(n), n))
            offset += n
        Tr, Tl, pr, pl = (torch.cat(x) for x in (Tr, Tl, pr, pl))
        i, j = (torch.as_tensor(np.concatenate(x), device=Tr.device) for x in (i, j))
        depth = torch.cat([
            e_phh_both(hands, Tr[i[k:k + cfg.batch_size]], Tl[j[k:k + cfg.batch_size]],
                       pr[i[k:k + cfg.batch_size]], pl[j[k:k + cfg.batch_size]])[1]
            for k in range(0, len(i), cfg.batch_size)
        ]).cpu().numpy()
    sizes = [len(g[0]) ** 2 for g in groups]
    return [d.reshape(len(g[0]), len(g[0])) for d, g in zip(np.split(depth, np.cumsum(sizes)[:-1]), groups)]


@dataclass
class ObjectWork:
    """One object prepared for the optimisation (:func:`prepare_object`): its energy (one unit-scale
    mesh SDF), source poses ``rp`` and their mirrors ``lp`` (N, 31), scales (N,), the counts so far, the
    mirror plane, the source rows of each scale that passed the filter (``groups``) and, once scored
    (:func:`score_works`), the pairs (2, P) of source rows (right, left) to optimise."""

    obj: object
    energy: PairEnergy
    rp: torch.Tensor
    lp: torch.Tensor
    scale: np.ndarray
    counts: dict
    plane: MirrorPlane
    groups: list
    pairs: np.ndarray | None = None
    seconds: dict = field(default_factory=dict)   # per pipeline step (StageClock) -> counts["stage_seconds"]


class StageClock:
    """Seconds per named step: ``clock(name)`` ends the running step and starts ``name`` (telling
    ``inner(name)``, e.g. a progress bar), ``clock.stop()`` ends the last; the times add up into ``seconds``."""

    def __init__(self, seconds: dict, inner=None):
        self.seconds, self.inner, self.name, self.t0 = seconds, inner, None, 0.0

    def __call__(self, name: str | None) -> None:
        now = time.perf_counter()
        if self.name is not None:
            self.seconds[self.name] = self.seconds.get(self.name, 0.0) + now - self.t0
        self.name, self.t0 = name, now
        if name is not None and self.inner is not None:
            self.inner(name)

    def stop(self) -> None:
        self(None)


def stage_seconds(work: ObjectWork) -> dict:
    """The work's step times, rounded to milliseconds, for its manifest entry."""
    return {k: round(v, 3) for k, v in work.seconds.items()}


def prepare_object(obj, right_pose: np.ndarray, scale: np.ndarray, hands: DualHands, cfg: SymOptConfig,
                   device: str = "cpu", tick=None, score: bool = True) -> ObjectWork:
    """SymOpt's per-object steps before the optimisation: project the sources onto the joint limits, find the
    mirror plane, and per scale filter the sources and mirror them; then (``score``, else left to
    :func:`score_works` for several objects at once) score all same-scale (right, left) pairs, discarding
    those deeper than ``discard_depth``. ``tick(n)`` is told of the pairs dropped or discarded."""
    tick = tick or (lambda n: None)
    t0 = time.perf_counter()
    right_pose, scale = right_pose[:cfg.max_sources], scale[:cfg.max_sources]
    right_pose, projection = project_sources(hands.right, right_pose)
    surface, _, _ = obj.sample_surface(cfg.n_object_points, seed=cfg.seed)
    plane = find_mirror_plane(surface, device=device, center=surface_centroid(obj.vertices, obj.faces))
    normal = torch.as_tensor(plane.normal, dtype=torch.float32, device=device)
    counts = dict(sources=len(right_pose), sources_projected=int((projection > PROJECTION_TOL).sum()),
                  max_projection=float(projection.max(initial=0.0)), sources_dropped=0, proposals=0, discarded=0,
                  optimised=0, kept=0)
    energy = PairEnergy(hands, MeshSDF(obj.vertices, obj.faces, device=device, check_finite=False,
                                       grid_nodes=object_grid_nodes(device)), cfg)
    rp = torch.as_tensor(right_pose, dtype=torch.float32, device=device)
    lp = torch.zeros_like(rp)                            # mirrors of the sources that pass the filter
    groups = []                                          # source rows of each scale that passed the filter
    for s in np.unique(scale):
        idx = np.flatnonzero(scale == s)
        pts = torch.as_tensor(surface * s, dtype=torch.float32, device=device)[None]
        ok, _ = filter_sources(hands, pts, rp[idx], cfg)
        counts["sources_dropped"] += int((~ok).sum())
        tick(len(idx) ** 2 - int(ok.sum()) ** 2)
        idx = idx[ok]
        if len(idx) == 0:
            continue
        lp[idx] = mirror_pose(rp[idx], normal, torch.as_tensor(plane.center * s, dtype=torch.float32, device=device))
        groups.append(idx)
    work = ObjectWork(obj, energy, rp, lp, scale, counts, plane, groups)
    work.seconds["prepare"] = time.perf_counter() - t0
    if score:
        score_works([work], cfg, tick)
    return work


def score_works(works: list[ObjectWork], cfg: SymOptConfig, tick=None) -> None:
    """Score the same-scale pairs of every prepared object in one batched pass (:func:`score_groups`) and
    keep, as each work's ``pairs``, those whose initial hand-hand depth is at most ``discard_depth``;
    ``tick(n)`` is told of the pairs discarded."""
    tick = tick or (lambda n: None)
    t0 = time.perf_counter()
    groups = [(w, idx) for w in works for idx in w.groups]
    depths = score_groups(works[0].energy.hands, [(w.rp[idx], w.lp[idx]) for w, idx in groups], cfg) if groups else []
    pairs = {id(w): [np.zeros((2, 0), np.int64)] for w in works}   # (2, P_s) source rows (right, left) per scale
    for (w, idx), depth in zip(groups, depths):
        ii, jj = np.nonzero(depth <= cfg.discard_depth)
        w.counts["proposals"] += depth.size
        w.counts["discarded"] += depth.size - len(ii)
        tick(depth.size - len(ii))
        pairs[id(w)].append(np.stack((idx[ii], idx[jj])))
    for w in works:
        w.pairs = np.concatenate(pairs[id(w)], 1)
    share_seconds(works, "score", time.perf_counter() - t0, [w.counts["proposals"] for w in works])


def share_seconds(works: list[ObjectWork], name: str, seconds: float, weights: list) -> None:
    """Add ``seconds`` of a step the works ran together to each work's ``name``, shared by ``weights``."""
    total = float(sum(weights))
    for w, n in zip(works, weights):
        w.seconds[name] = w.seconds.get(name, 0.0) + seconds * (n / total if total else 1.0 / len(works))


def finish_object(work: ObjectWork, arrays: dict, cfg: SymOptConfig, stage=None, workers: int = 1) -> dict:
    """SymOpt's per-object steps after the optimisation, on the pairs the sampled test kept (``arrays``):
    the contact rule (:func:`accept_contact`, before and after the full check), the full-geometry
    acceptance (:func:`accept_full`; ``stage(name)`` is told as each step starts), the terms measured on the stored poses
    (:func:`measure_kept`) and the squeeze poses (:func:`add_squeeze`); fills ``work.counts``. ``workers``:
    processes for the balance's linear programs (:func:`accept_balance`; the same results for any number)."""
    return finish_works([work], [arrays], cfg, stage, workers)[0]


def finish_works(works: list[ObjectWork], arrays: list[dict], cfg: SymOptConfig, stage=None, workers: int = 1,
                 refine=None) -> list[dict]:
    """:func:`finish_object` of several objects: the full check's refinement rounds optimise the failing pairs of
    all of them together (``refine``, see :func:`accept_full_many`; its seconds, stage ``refinement``, shared by the
    pairs refined, those of the dense checks, ``full check``, by the pairs checked), the balance's linear programs
    of all of them in one call (:func:`accept_balance_many`), every other step runs object by object. The same
    arrays and counts as :func:`finish_object` on each."""
    out, contacts, clocks = list(arrays), [], [StageClock(w.seconds, stage) for w in works]
    for k, (w, clock) in enumerate(zip(works, clocks)):
        w.counts["kept_sampled"] = int(len(out[k]["right_pose"]))
        clock("contact rule")
        out[k], c = accept_contact(w.energy, out[k], cfg, w.counts, "failed_contact_first")
        contacts.append(c)
        clock.stop()
    full = [k for k, a in enumerate(out) if cfg.full_check and len(a["right_pose"])]
    if full:
        t0 = time.perf_counter()
        if stage is not None:
            stage("full check")
        items = [(works[k].energy, full_geometry_check(works[k].energy.hands, works[k].obj, float(works[k].scale.max()),
                                                       cfg.full_spacing, cfg.full_face_spacing,
                                                       stop_above=cfg.depth_threshold), out[k],
                  works[k].counts, partial(refine_object_points, works[k].obj, float(works[k].scale.max()), cfg))
                 for k in full]
        sizes, spent = [len(out[k]["right_pose"]) for k in full], []

        def timed_refine(*args):   # the refinement rounds' optimisation, timed apart from the dense checks
            t = time.perf_counter()
            res = (refine or refine_batches)(*args)
            spent.append(time.perf_counter() - t)
            return res

        for k, a in zip(full, accept_full_many(items, cfg, timed_refine)):
            out[k] = a
        share_seconds([works[k] for k in full], "full check", time.perf_counter() - t0 - sum(spent), sizes)
        refined = [works[k] for k in full if works[k].counts["failed_full_first"]]
        if spent:   # shared by the pairs refined (objects with none have no such stage, as on their own)
            share_seconds(refined, "refinement", sum(spent), [w.counts["failed_full_first"] for w in refined])
    for k, (w, clock) in enumerate(zip(works, clocks)):
        if cfg.full_check:   # the full check's refinement moved some poses: the rule again, on the final ones
            if k not in full:
                out[k] = dict(out[k], **{key: np.zeros(0, np.float32) for key in FULL_KEYS})
            clock("full check" if k in full else "contact rule")
            out[k], contacts[k] = accept_contact(w.energy, out[k], cfg, w.counts, "failed_contact")
            clock.stop()
    t0 = time.perf_counter()   # the balance of all objects' pairs at once (the last rule's contacts: final poses)
    if stage is not None:
        stage("balance")
    sizes = [len(a["right_pose"]) for a in out]
    out = accept_balance_many([(a, w.counts, c) for a, w, c in zip(out, works, contacts)], cfg, workers)
    share_seconds(works, "balance", time.perf_counter() - t0, sizes)
    for k, (w, clock) in enumerate(zip(works, clocks)):
        energy, counts = w.energy, w.counts
        clock("measure")
        out[k] = measure_kept(energy, out[k], cfg)
        if cfg.squeeze_depth > 0:
            clock("squeeze poses")
            out[k] = add_squeeze(energy, out[k], cfg)
        clock.stop()
        counts["stage_seconds"] = stage_seconds(w)
        counts["kept"] = int(len(out[k]["right_pose"]))
        counts["mean_steps"] = float(out[k]["steps"].mean()) if counts["kept"] else 0.0
    return out


def symopt_object(obj, right_pose: np.ndarray, scale: np.ndarray, hands: DualHands, cfg: SymOptConfig,
                  device: str = "cpu", progress=None, record: tuple[int, int] = (0, 0),
                  trajectory_out: dict | None = None, stage=None, workers: int = 1) -> tuple[dict, dict, MirrorPlane]:
    """Run SymOpt on one object's right-hand grasps (N, 31) with their scales (N,).

    ``obj`` is a normalised :class:`~dhagrasp_warp.objects.ObjectMesh`; grasp k lives in the frame of
    ``obj.vertices * scale[k]``. Sources are filtered and paired per scale; the surviving pairs of
    all scales are then optimised in shared batches. Returns the kept pairs' arrays, counts, and
    the mirror plane. ``progress(n)`` is told of every same-scale pair as it is dropped, discarded
    or optimised (:func:`pair_total` of them in all). Several objects in one stream of batches:
    :func:`~dhagrasp_warp.symopt.stream.symopt_objects` (the same results).
    """
    tick = progress or (lambda n: None)
    work = prepare_object(obj, right_pose, scale, hands, cfg, device, tick)
    t0 = time.perf_counter()
    arrays, trajectory = _optimise_batches(work.energy, work.rp, work.lp, work.scale, work.pairs, cfg, work.counts,
                                           tick, record)
    work.seconds["optimise"] = time.perf_counter() - t0
    arrays = finish_object(work, arrays, cfg, stage, workers)
    if trajectory_out is not None:   # the first optimisation phase of the first pairs (record = (every, K))
        trajectory_out.update(trajectory_rows(trajectory, arrays))
    return arrays, work.counts, work.plane


def count_optimised(counts: dict, res: dict, cfg: SymOptConfig) -> None:
    """Add an optimisation's pairs (``res``: :func:`optimise_pairs`' arrays) to ``counts``: ``optimised`` (those
    that made a step) and, with the stall test on, ``stalled`` (those it stopped: not kept, before ``max_steps``)."""
    counts["optimised"] += int((res["steps"] > 0).sum())
    if cfg.stall_steps:
        counts["stalled"] = counts.get("stalled", 0) + int((~res["kept"] & (res["steps"] < cfg.max_steps)).sum())


def kept_arrays(res: dict, pairs: np.ndarray, scale: np.ndarray) -> dict:
    """The kept rows of an optimisation's result ``res`` (:func:`optimise_pairs`' dict) of pairs (2, B) of
    source rows at the sources' scales (N,), with ``right_source``, ``left_source`` and ``scale`` added."""
    keep = res.pop("kept")
    res.update(right_source=pairs[0], left_source=pairs[1], scale=scale[pairs[0]].astype(np.float32))
    return {key: v[keep] for key, v in res.items()}


def _optimise_batches(energy: PairEnergy, rp: torch.Tensor, lp: torch.Tensor, scale: np.ndarray, pairs: np.ndarray,
                      cfg: SymOptConfig, counts: dict, tick, record: tuple[int, int] = (0, 0)) -> tuple[dict, dict]:
    """Optimise pairs (2, P) of source rows, of any scales, in batches of ``batch_size``; the kept pairs'
    arrays, and with ``record = (every, K)`` the trajectory of the first K pairs (``trajectory_right``,
    ``trajectory_left`` (T, K, 31), ``sources`` (2, K) source rows), else {}.

    Mixing scales in a batch changes no result (see :func:`optimise_pairs`) and saves the GPU the
    per-step latency of one batch per scale.
    """
    scale_t = torch.as_tensor(scale, dtype=torch.float32, device=rp.device)
    parts, trajectory = [], {}
    for k in range(0, pairs.shape[1], cfg.batch_size):
        bi, bj = pairs[:, k:k + cfg.batch_size]
        every = record[0] if k == 0 else 0
        res = optimise_pairs(energy, rp[bi], lp[bj], scale_t[bi], cfg, record_every=every, record_pairs=record[1])
        if every:
            trajectory = {key: res.pop(key) for key in ("trajectory_right", "trajectory_left")}
            trajectory["sources"] = np.stack((bi, bj))[:, :record[1]]
        count_optimised(counts, res, cfg)
        parts.append(kept_arrays(res, np.stack((bi, bj)), scale))
        tick(len(bi))
    arrays = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]} if parts else empty_arrays()
    return arrays, trajectory


def trajectory_rows(trajectory: dict, arrays: dict) -> dict:
    """The recorded trajectory of the kept pairs among the recorded ones, as ``scenes`` and the viewer
    read it (``trajectories/<code>.npz``): right_pose, left_pose (T, K, 31; left in the left hand's
    convention), pair_index (K,): each pair's row in the object's grasp file, scale (K,)."""
    if not trajectory:
        return {}
    row = {(int(r), int(l)): i for i, (r, l) in enumerate(zip(arrays["right_source"], arrays["left_source"]))}
    rows = np.array([row.get((int(a), int(b)), -1) for a, b in trajectory["sources"].T], np.int64)
    kept = rows >= 0
    if not kept.any():
        return {}
    return {"right_pose": trajectory["trajectory_right"][:, kept], "left_pose": trajectory["trajectory_left"][:, kept],
            "pair_index": rows[kept], "scale": arrays["scale"][rows[kept]]}


FULL_KEYS = ("depth_ho_full", "depth_hh_full", "depth_oh_full")
OBJECT_GRID_NODES = 32         # nodes along the longest side of each object's signed-distance grid on the CPU
OBJECT_GRID_NODES_CUDA = 128   # the same on CUDA (object_grid_nodes)
PROJECTION_TOL = 1.0e-6  # rad: a source whose joints moved more than this onto the limits counts as projected


def object_grid_nodes(device) -> int:
    """Nodes along the longest side of the signed-distance grid each object gets for SymOpt's step (E_pho's depths,
    E_dis): a finer grid proves more points outside and more signs (fewer mesh and winding-number queries), for a
    longer build once an object. 128 on CUDA, where it builds in well under a second; 32 on the CPU, where 128
    takes about 3 s an object of the DexGraspNet sample, more than a short run's steps give back (docs/performance.md).
    The results are the same for any count (``kernels/mesh_sdf``)."""
    return OBJECT_GRID_NODES_CUDA if str(device).startswith("cuda") else OBJECT_GRID_NODES


def project_sources(hand: ShadowHand, right_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Source poses (N, 31) with their joints projected onto the hand's limits, before anything is
    measured (docs/symopt.md), and how far each moved (N,) (rad, the largest joint change)."""
    lo, hi = hand.joint_lower.cpu().numpy(), hand.joint_upper.cpu().numpy()
    pose = np.array(right_pose, dtype=np.float32, copy=True)
    joints = np.clip(pose[:, JOINTS], lo, hi)
    moved = np.abs(joints - pose[:, JOINTS]).max(axis=1, initial=0.0)
    pose[:, JOINTS] = joints
    return pose, moved


def full_geometry_check(hands: DualHands, obj, max_scale: float, spacing: float = 5.0e-4,
                        face_spacing: float = 2.0e-3, object_grid: float | None = None,
                        stop_above: float | None = None) -> FullGeometryCheck:
    """The full-geometry acceptance test of one object: every hand's dense visual-mesh points (edges
    ``spacing`` apart, faces on a grid of ``face_spacing``) and the object's vertices and edge
    samples ``spacing`` (m) apart at its largest scale (``object_grid``: the step of the object's
    distance grid at unit scale; ``stop_above``: the depth past which a pair's depths are only lower
    bounds; see :class:`FullGeometryCheck`)."""
    object_points = surface_grid(obj.vertices, obj.faces, spacing / max_scale, interior=False)
    return FullGeometryCheck(hands.right_sdf, hands.left_sdf, hands.right.dense_surface_points(spacing, face_spacing),
                             hands.left.dense_surface_points(spacing, face_spacing), obj.vertices, obj.faces,
                             object_points, object_grid=object_grid, stop_above=stop_above)


def full_depths(check: FullGeometryCheck, hands: DualHands, right_pose, left_pose, scale, batch: int = 1024) -> dict:
    """The full-geometry depths (dict of (B,) numpy) of pose pairs (B, 31) at object scales (B,)."""
    dev = hands.right.device
    rp, lp = (torch.as_tensor(np.asarray(x), dtype=torch.float32, device=dev) for x in (right_pose, left_pose))
    sc = torch.as_tensor(np.asarray(scale), dtype=torch.float32, device=dev)
    parts = []
    with torch.no_grad():
        for k in range(0, len(rp), batch):
            Tr = hands.right.link_transforms(rp[k:k + batch])
            Tl = hands.left.link_transforms(lp[k:k + batch])
            parts.append({key: v.cpu().numpy() for key, v in check(Tr, Tl, sc[k:k + batch]).items()})
    return {key: np.concatenate([p[key] for p in parts]) if parts else np.zeros(0, np.float32) for key in FULL_KEYS}


def _passes(full: dict, threshold: float) -> np.ndarray:
    return (full["depth_ho_full"] <= threshold) & (full["depth_hh_full"] <= threshold) & \
        (full["depth_oh_full"] <= threshold)


def accept_full(energy: PairEnergy, check: FullGeometryCheck, arrays: dict, cfg: SymOptConfig, counts: dict,
                object_points: np.ndarray | None = None) -> dict:
    """Keep only the pairs that pass the full-geometry acceptance test; pairs that pass the sampled
    test but fail the full one are optimised further, from where they stopped, with denser hand
    points (``refine_points``, one round each, stopping once the sampled depths are below
    ``refine_margin * depth_threshold``), and checked again; those still failing are dropped
    (``counts["failed_full"]``). ``object_points``: the object's unit-scale points of E_poh in the refinement
    (:func:`refine_object_points`; None: hand points only). Adds the full depths to ``arrays``."""
    return accept_full_many([(energy, check, arrays, counts, lambda: object_points)], cfg)[0]


def accept_full_many(items: list[tuple], cfg: SymOptConfig, refine=None) -> list[dict]:
    """:func:`accept_full` of several objects' pairs, ``items`` [(energy, check, arrays, counts, object_points)]
    (``object_points()``: the object's E_poh points or None, asked for only if some pair of it fails),
    with each refinement round's failing pairs of all objects optimised in one go: ``refine(hands, sdfs, parts,
    cfg)`` (dense ``hands``, and per part (a group of one object's failing pairs, :func:`refine_groups`) the
    object's unit-scale sdf and a dict of the pairs' right_pose, left_pose (R, 31) and scale (R,), with
    ``object_points`` for the pairs refined with E_poh; the round's tightened ``cfg``) -> per part {right_pose,
    left_pose, steps}; default :func:`refine_batches`, object by object. The same results for any ``refine`` whose
    pairs' trajectories are their own (:func:`optimise_pairs`, :func:`~dhagrasp_warp.symopt.stream.refine_stream`)."""
    refine = refine or refine_batches
    hands = items[0][0].hands
    arrays, ok, points = [], [], {}   # points: per object refined, its E_poh points (made when first needed)
    for _, check, a, counts, _ in items:
        full = full_depths(check, hands, a["right_pose"], a["left_pose"], a["scale"])
        ok.append(_passes(full, cfg.depth_threshold))
        counts["failed_full_first"] = int((~ok[-1]).sum())
        arrays.append(dict(a, **full))
    for n_points in cfg.refine_points:
        bad = [np.flatnonzero(~o) for o in ok]
        if not any(len(b) for b in bad):
            break
        tight = replace(cfg, depth_threshold=cfg.depth_threshold * cfg.refine_margin, max_steps=cfg.refine_steps)
        now = [k for k, b in enumerate(bad) if len(b)]   # an object with none failing is done (no more rounds)
        points.update({k: items[k][4]() for k in now if k not in points})
        groups = [(k, g, p) for k in now for g, p in refine_groups(arrays[k], bad[k], points[k], cfg)]
        parts = [{key: arrays[k][key][g] for key in ("right_pose", "left_pose", "scale")} for k, g, _ in groups]
        for part, (_, _, p) in zip(parts, groups):
            if p is not None:
                part["object_points"] = p
        res = refine(hands.with_points(n_points, cfg.seed), [items[k][0].sdf for k, _, _ in groups], parts, tight)
        for (k, g, _), r in zip(groups, res):
            a = arrays[k]
            a["right_pose"][g], a["left_pose"][g] = r["right_pose"], r["left_pose"]
            a["steps"][g] += r["steps"]
        for k in now:
            a, b, (_, check, _, counts, _) = arrays[k], bad[k], items[k]
            redo = full_depths(check, hands, a["right_pose"][b], a["left_pose"][b], a["scale"][b])
            for key, v in redo.items():
                a[key][b] = v
            ok[k][b] = _passes(redo, cfg.depth_threshold)
            counts[f"failed_full_after_{n_points}"] = int((~ok[k]).sum())
    for (_, _, _, counts, _), o in zip(items, ok):
        counts["failed_full"] = int((~o).sum())
    return [{key: v[o] for key, v in a.items()} for a, o in zip(arrays, ok)]


def refine_groups(arrays: dict, bad: np.ndarray, object_points: np.ndarray | None, cfg: SymOptConfig) -> list:
    """The failing pairs ``bad`` (rows of ``arrays``, with their latest full depths) of one object in a refinement
    round, as [(rows, object_points or None)]: those with an object point deeper than ``depth_threshold`` in a
    hand (``depth_oh_full``) refined with E_poh on ``object_points``, the others with hand points only (as
    without E_poh: E_poh joins only where the full check found the object inside a hand)."""
    if object_points is None:
        return [(bad, None)]
    poh = arrays["depth_oh_full"][bad] > cfg.depth_threshold
    return [(rows, points) for rows, points in ((bad[poh], object_points), (bad[~poh], None)) if len(rows)]


def refine_batches(hands: DualHands, sdfs: list, parts: list[dict], cfg: SymOptConfig) -> list[dict]:
    """The refinement of :func:`accept_full_many`, object by object in batches of ``batch_size``
    (:func:`optimise_pairs`)."""
    dev, out = hands.right.device, []
    for sdf, part in zip(sdfs, parts):
        points = part.get("object_points")
        energy, res = PairEnergy(hands, sdf, cfg, None if points is None else [points]), []
        for k in range(0, len(part["scale"]), cfg.batch_size):
            res.append(optimise_pairs(energy, *(torch.as_tensor(part[key][k:k + cfg.batch_size], device=dev)
                                                for key in ("right_pose", "left_pose", "scale")), cfg))
        out.append({key: np.concatenate([r[key] for r in res]) for key in ("right_pose", "left_pose", "steps")})
    return out


CONTACT_KEYS = ("contact_links_right", "contact_links_left")


@dataclass(frozen=True)
class PrimitiveContacts:
    """Per pair, each link of the right hand then of the left (N, 2L), measured on the collision primitives
    (the simulator's hand) at the stored poses: signed distance to the object, the object's surface point
    nearest the link and the inward unit normal there (:func:`~dhagrasp_warp.collision.link_contacts`), for the
    links within ``contact_tolerance``; the others (no contact) distance inf, point and normal 0."""

    distance: np.ndarray  # (N, 2L)
    point: np.ndarray     # (N, 2L, 3)
    normal: np.ndarray    # (N, 2L, 3)

    def take(self, keep: np.ndarray) -> "PrimitiveContacts":
        return PrimitiveContacts(self.distance[keep], self.point[keep], self.normal[keep])


def primitive_contacts(energy: PairEnergy, arrays: dict, cfg: SymOptConfig) -> PrimitiveContacts:
    """:class:`PrimitiveContacts` of the pairs of ``arrays``: one pass of the primitives' distances, shared by
    the contact rule and the balance."""
    hands, parts = energy.hands, []
    cols = (hands.collision, hands.left_collision)
    samples = [c.contact_samples() for c in cols]
    for rp, lp, sc in _stored_batches(energy, arrays, cfg):
        found = [link_contacts(col, smp, energy.sdf, sc, hand.link_transforms(pose), within=cfg.contact_tolerance)
                 for hand, col, smp, pose in zip((hands.right, hands.left), cols, samples, (rp, lp))]
        parts.append([torch.cat(z, 1).cpu().numpy() for z in zip(*found)])
    if not parts:
        L = sum(c.num_links for c in cols)
        return PrimitiveContacts(np.zeros((0, L), np.float32), np.zeros((0, L, 3), np.float32),
                                 np.zeros((0, L, 3), np.float32))
    return PrimitiveContacts(*(np.concatenate(z) for z in zip(*parts)))


def contact_links(energy: PairEnergy, arrays: dict, cfg: SymOptConfig,
                  contacts: PrimitiveContacts | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per pair and hand: whether the hand passes the contact rule (:func:`~dhagrasp_warp.collision.opposed_contact`)
    and how many of its links touch the object, measured on the collision primitives (the simulator's
    hand) at the stored poses (``contacts``, else measured here): ((N, 2) bool, (N, 2) int)."""
    contacts = primitive_contacts(energy, arrays, cfg) if contacts is None else contacts
    cols = (energy.hands.collision, energy.hands.left_collision)
    d = torch.as_tensor(contacts.distance)
    split = torch.split(d, [c.num_links for c in cols], dim=1)
    ok = [opposed_contact(ds, col.link_parts.cpu(), cfg.contact_tolerance, cfg.min_contact_links) for ds, col in zip(split, cols)]
    links = [(ds <= cfg.contact_tolerance).sum(-1) for ds in split]
    return torch.stack(ok, 1).numpy(), torch.stack(links, 1).numpy()


def accept_contact(energy: PairEnergy, arrays: dict, cfg: SymOptConfig, counts: dict,
                   key: str) -> tuple[dict, PrimitiveContacts]:
    """With ``cfg.contact_rule``, keep only the pairs whose two hands each touch the object with the
    thumb and another finger on at least ``min_contact_links`` links (within ``contact_tolerance``, on
    the collision primitives; ``counts[key]`` the pairs dropped); always store each hand's number of
    touching links (``contact_links_right`` / ``contact_links_left``). Returns the pairs and their
    :class:`PrimitiveContacts` (for :func:`accept_balance`). Measures, never moves, a pose."""
    contacts = primitive_contacts(energy, arrays, cfg)
    ok, links = contact_links(energy, arrays, cfg, contacts)
    arrays = dict(arrays, contact_links_right=links[:, 0], contact_links_left=links[:, 1])
    if not cfg.contact_rule:
        return arrays, contacts
    keep = ok.all(1)
    counts[key] = int((~keep).sum())
    return {k: v[keep] for k, v in arrays.items()}, contacts.take(keep)


def accept_balance(energy: PairEnergy, arrays: dict, cfg: SymOptConfig, counts: dict,
                   contacts: PrimitiveContacts | None = None, workers: int = 1) -> dict:
    """Store each pair's ``mu_balance`` (to 0.01), the least friction at which the contacts of both hands (the links
    within ``contact_tolerance`` of the object, on their collision primitives, at the stored poses: ``contacts``,
    else measured here) can push on the object in equilibrium, each normal force at least ``balance_share`` of
    their mean (:func:`~dhagrasp_warp.balance.balance_friction`); with ``balance_friction`` > 0 keep only the pairs
    whose ``mu_balance`` is at most it (``counts["failed_balance"]`` the others). A squeeze presses every
    contact link into the object: contacts that cannot balance each other at the friction they meet
    push the object out. Measures, never moves, a pose. ``workers`` > 1: the pairs' linear programs over
    that many processes (:func:`~dhagrasp_warp.balance.balance_frictions`). Several objects' pairs in one
    call of the linear programs: :func:`accept_balance_many`."""
    c = primitive_contacts(energy, arrays, cfg) if contacts is None else contacts
    return accept_balance_many([(arrays, counts, c)], cfg, workers)[0]


def accept_balance_many(items: list[tuple], cfg: SymOptConfig, workers: int = 1) -> list[dict]:
    """:func:`accept_balance` of several objects' pairs, ``items`` [(arrays, counts, contacts)], their linear
    programs shared out over the ``workers`` together (the same values as object by object)."""
    upper = cfg.balance_friction if cfg.balance_friction > 0 else BALANCE_MAX_MU   # a failing pair: one LP
    sets = [[(p[t], n[t]) for t, p, n in zip(c.distance <= cfg.contact_tolerance, c.point, c.normal)]
            for _, _, c in items]
    mu = balance_frictions([x for s in sets for x in s], cfg.balance_share, upper, workers)
    out, start = [], 0
    for (arrays, counts, _), s in zip(items, sets):
        arrays = dict(arrays, mu_balance=np.asarray(mu[start:start + len(s)], np.float32).reshape(-1))
        start += len(s)
        if cfg.balance_friction > 0:
            keep = arrays["mu_balance"] <= cfg.balance_friction
            counts["failed_balance"] = int((~keep).sum())
            arrays = {k: v[keep] for k, v in arrays.items()}
        out.append(arrays)
    return out


def _stored_batches(energy: PairEnergy, arrays: dict, cfg: SymOptConfig):
    """The stored (right_pose, left_pose, scale) of ``arrays`` as tensors on the hands' device, in
    batches of ``batch_size`` pairs."""
    dev = energy.hands.right.device
    for k in range(0, len(arrays["right_pose"]), cfg.batch_size):
        yield tuple(torch.as_tensor(arrays[key][k:k + cfg.batch_size], device=dev)
                    for key in ("right_pose", "left_pose", "scale"))


def measure_kept(energy: PairEnergy, arrays: dict, cfg: SymOptConfig) -> dict:
    """The sampled terms (e_phh, e_pho, depth_hh, depth_ho at the optimiser's points) and the
    fingertip gaps, measured on the final stored poses, so that every stored number is of the stored pose."""
    if len(arrays["right_pose"]) == 0:
        return dict(arrays, tip_gap=np.zeros(0, np.float32))
    parts = []
    with torch.no_grad():
        for rp, lp, sc in _stored_batches(energy, arrays, cfg):
            _, e_phh, e_pho, d_hh, d_ho = energy(rp, lp, sc)
            Tr, Tl = energy.hands.right.link_transforms(rp), energy.hands.left.link_transforms(lp)
            pr, pl = energy.hands.posed_points(Tr, Tl)
            gap = fingertip_gap(energy.hands, energy.sdf, pr, pl, sc).mean(-1)
            parts.append({"e_phh": e_phh, "e_pho": e_pho, "depth_hh": d_hh, "depth_ho": d_ho, "tip_gap": gap})
    out = dict(arrays)
    out.update({key: torch.cat([p[key] for p in parts]).cpu().numpy() for key in parts[0]})
    return out


def add_squeeze(energy: PairEnergy, arrays: dict, cfg: SymOptConfig) -> dict:
    """``right_squeeze`` / ``left_squeeze`` (N, 31): each hand's squeeze pose (:mod:`dhagrasp_warp.squeeze`,
    DexGraspNet's and DexGraspBench's drive target: every contact link ``squeeze_depth`` into the object
    along its contact normal), computed from the stored poses, which stay as they are."""
    parts = []
    for rp, lp, sc in _stored_batches(energy, arrays, cfg):
        r, l = squeeze_pairs(energy.hands, energy.sdf, rp, lp, sc, depth=cfg.squeeze_depth)
        parts.append((r.float().cpu().numpy(), l.float().cpu().numpy()))
    empty = np.zeros((0, POSE_DIM), np.float32)
    return dict(arrays, right_squeeze=np.concatenate([p[0] for p in parts]) if parts else empty,
                left_squeeze=np.concatenate([p[1] for p in parts]) if parts else empty)


def pair_total(scale: np.ndarray, cfg: SymOptConfig) -> int:
    """Same-scale (right, left) pairs of an object's sources, before any filter."""
    _, n = np.unique(np.asarray(scale)[:cfg.max_sources], return_counts=True)
    return int((n.astype(np.int64) ** 2).sum())


def empty_arrays() -> dict:
    f = np.zeros(0, dtype=np.float32)
    return {"right_pose": np.zeros((0, POSE_DIM), np.float32), "left_pose": np.zeros((0, POSE_DIM), np.float32),
            "steps": np.zeros(0, np.int64), "e_phh_init": f, "e_pho_init": f, "e_phh": f, "e_pho": f,
            "depth_hh": f, "depth_ho": f, "right_source": np.zeros(0, np.int64),
            "left_source": np.zeros(0, np.int64), "scale": f}

"""The energy terms of the paper and of DexGraspNet, one named function each; the pipelines compose them.

DHAGrasp (the paper) numbers its equations: Eq. 1 E_phh, Eq. 2 E_pho, Eq. 3 E = lambda_phh E_phh +
lambda_pho E_pho, Eq. 6 E_T = lambda_pen E_pen + lambda_con E_con + lambda_D E_D; L_pen (Sec. IV-B2) and
E_con, E_D (after Eq. 6) are defined in the text. The seeding terms are DexGraspNet's (Wang et al., ICRA
2023, Sec. III-B: E = E_fc + w_dis E_dis + w_pen E_pen + w_spen E_spen + E_joints).

====================  ==================================  =============================  ============================
function              term                                equation                       used by
====================  ==================================  =============================  ============================
``e_phh``             E_phh, left points in right hand    DHAGrasp Eq. 1                 L_pen, TTA E_pen
``e_phh_both``        E_phh both ways, and the max depth  DHAGrasp Eq. 1, both hands     SymOpt
``e_pho``             E_pho, both hands in the object     DHAGrasp Eq. 2                 L_pen, TTA E_pen
``object_depth``      E_pho's per-point depths, scaled    DHAGrasp Eq. 2                 SymOpt (E_pho, depth_ho)
``e_poh_both``        E_poh, object points in the hands   -- (full check's depth_oh)     SymOpt's refinement rounds
``e_pho_phh``         E_pho + E_phh (one way)             L_pen (IV-B2); E_pen, Eq. 6    Dir2Grasp L_pen, TTA
``e_con``             E_con, fingertip contact            DHAGrasp Eq. 6                 TTA
``e_d``               E_D, affordance directions          DHAGrasp Eq. 6                 TTA
``e_dis``             E_dis on fingertips, capped         DexGraspNet E_dis, capped      the reference of e_pho_dis
``e_pho_dis``         object_depth and e_dis, one query   DHAGrasp Eq. 2; DexGraspNet    SymOpt (energy="contact")
                      of each fingertip point             E_dis, capped
``fingertip_gap``     fingertip distance (a measure)      --                             SymOpt (stored tip_gap)
``e_pen_capsules``    E_pen, object in the primitives     DexGraspNet E_pen              SymOpt filter, seed measure
``e_pen_spheres``     E_pen surrogate on spheres          DexGraspNet E_pen (surrogate)  seed search
``force_closure``     E_fc                                DexGraspNet E_fc               seed search
``contact_distance``  E_dis per contact (uncapped)        DexGraspNet E_dis              seed search
``self_penetration``  E_spen                              DexGraspNet E_spen             seed search
``joint_violation``   E_joints                            DexGraspNet E_joints           seed search
====================  ==================================  =============================  ============================

The Warp-backed torch wrappers (``energies.MeshSDF``, ``energies.HandSDF``, ``collision.HandCollision``)
stay where they are; the terms here call them. A new energy term goes here, with its equation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .collision import HandCollision, e_pen
from .contact import NUM_PARTS
from .energies import CULL_SLACK, MeshSDF, MeshSDFSet, e_phh, e_pho, row_sum

if TYPE_CHECKING:
    from .dual_hands import DualHands
    from .hand import ShadowHand
    from .seed_energy import Spheres

__all__ = ["contact_distance", "e_con", "e_d", "e_dis", "e_pen_capsules", "e_pen_spheres", "e_phh", "e_phh_both",
           "e_pho", "e_pho_dis", "e_pho_phh", "e_poh_both", "fingertip_gap", "force_closure", "joint_violation",
           "object_depth", "object_sdf", "self_penetration"]


# --- DHAGrasp: E_phh, E_pho (Eq. 1-2), L_pen / E_pen (Sec. IV-B2, Eq. 6) -------------------------------------------

def e_phh_both(hands: DualHands, Tr, Tl, pr, pl):
    """E_phh (DHAGrasp Eq. 1) summed both ways, left points ``pl`` (B, N, 3) in the right hand and right
    points ``pr`` in the left hand (link transforms ``Tr``, ``Tl`` (B, L, 4, 4)), and the deepest point of
    either hand in the other: ((B,), (B,)). SymOpt's, so its depth threshold holds for either hand."""
    d_lr = hands.right_sdf.depth(pl, Tr)
    d_rl = hands.left_sdf.depth(pr, Tl)
    e = row_sum(d_lr) + row_sum(d_rl)
    return e, torch.maximum(d_lr.amax(-1), d_rl.amax(-1))


def e_poh_both(hands: DualHands, Tr, Tl, object_points: torch.Tensor):
    """E_poh, the object's points ``object_points`` (B, M, 3) (already at each pair's scale) inside either hand
    (link transforms ``Tr``, ``Tl`` (B, L, 4, 4)): the sum of their depths in both hands and the deepest,
    ((B,), (B,)). Not a term of the paper: the full-geometry check's third depth (``depth_oh_full``: the
    object's vertices and edge samples in a hand) as an energy, which E_pho (hand points in the object) cannot
    see when an object's edge or corner pokes into a hand between the hand's samples. Points far outside both
    hands (padding, say) cost only the hands' box tests and add nothing."""
    d_r = hands.right_sdf.depth(object_points, Tr)
    d_l = hands.left_sdf.depth(object_points, Tl)
    return row_sum(d_r) + row_sum(d_l), torch.maximum(d_r.amax(-1), d_l.amax(-1))


def object_sdf(sdf: MeshSDF | MeshSDFSet, points: torch.Tensor, scale: torch.Tensor,
               object_index: torch.Tensor | None = None, within: float | None = None) -> torch.Tensor:
    """Signed distance (B, N) of points (B, N, 3) to the unit-scale object ``sdf`` scaled by scale (B,),
    negative inside: sdf_s(p) = s sdf_1(p / s). With a :class:`MeshSDFSet`, ``object_index`` (B,) names
    each row's object (pairs of several objects in one batch). ``within`` (m): only distances below it are
    wanted; points surely farther (by the object's box or grid) get a huge distance and no gradient, unqueried
    (:meth:`~dhagrasp_warp.energies.MeshSDF.near`); the others the same values, bit for bit."""
    s = scale[:, None]
    q = points / s[..., None]
    if within is not None:
        r = within * (1.0 + CULL_SLACK) / scale
        return s * (sdf.near(q, r) if object_index is None else sdf.near(q, object_index, r))
    return s * (sdf(q) if object_index is None else sdf(q, object_index))


def object_depth(sdf: MeshSDF | MeshSDFSet, points: torch.Tensor, scale: torch.Tensor,
                 object_index: torch.Tensor | None = None) -> torch.Tensor:
    """Depth (B, N) of points (B, N, 3) in the unit-scale object ``sdf`` scaled by scale (B,):
    max(0, -sdf_s(p)); summed over both hands' points it is E_pho (DHAGrasp Eq. 2) at per-pair scales
    (``object_index``: each row's object of a :class:`MeshSDFSet`, see :func:`object_sdf`). Equal, values and
    gradients, to ``(-object_sdf(...)).clamp_min(0)``; points outside the object's box cost no mesh query
    (:meth:`~dhagrasp_warp.energies.MeshSDF.depth`)."""
    s = scale[:, None]
    q = points / s[..., None]
    return s * (sdf.depth(q) if object_index is None else sdf.depth(q, object_index))


def e_pho_phh(hands: DualHands, sdfs: list[MeshSDF], cloud: torch.Tensor, poses: torch.Tensor, points) -> torch.Tensor:
    """E_pho + E_phh (DHAGrasp Eq. 2 + Eq. 1, E_phh one way: left points in the right hand): the paper's
    L_pen (Sec. IV-B2) and TTA's E_pen (Eq. 6, "defined the same as L_pen"; not DexGraspNet's E_pen, see
    :func:`e_pen_capsules`). Per sample (B,) of poses (B, 2, 31) with their surface points (right, left),
    sample b on the object ``sdfs[cloud[b]]``: E_phh in one kernel set for the whole batch, E_pho in one
    per object. ``cloud`` (B,) int64 is read on the host (passed on the device: one sync)."""
    pr, pl = points
    phh = e_phh(hands.right_sdf, pl, hands.right.link_transforms(poses[:, 0]))
    host = cloud.cpu()
    objects = torch.unique(host).tolist()
    rows = [torch.nonzero(host == c)[:, 0] for c in objects]
    order = torch.cat(rows).to(pl.device, non_blocking=True)  # the batch grouped by object
    both = torch.cat((pr, pl), 1).index_select(0, order).split([len(r) for r in rows])
    pho = torch.cat([e_pho(sdfs[c], x) for c, x in zip(objects, both)])
    return torch.zeros_like(phh).index_copy(0, order, pho) + phh


# --- DHAGrasp: TTA's E_con and E_D (Eq. 6) -------------------------------------------------------------------------

def e_con(sdf: MeshSDF, both: torch.Tensor, tips: torch.Tensor) -> torch.Tensor:
    """E_con (DHAGrasp Eq. 6: AD(V_r^t, V_o) + AD(V_l^t, V_o)): sum over hands of the mean unsigned
    distance of the fingertip points ``tips`` (T,) int64 (indices, e.g. ``ShadowHand.fingertip_index``) of both
    hands' points (B, 2, Nh, 3) to the object -> (B,)."""
    return sdf.unsigned(both.index_select(2, tips)).mean(-1).sum(-1)


def e_d(hit: torch.Tensor, valid: torch.Tensor, both: torch.Tensor, part_of_point: torch.Tensor) -> torch.Tensor:
    """E_D (DHAGrasp Eq. 6: AD(V_r, V^I(D_r)) + AD(V_l, V^I(D_l))): sum over hands of the mean, over the
    parts k with a valid hit V^I(D_k) (``hit`` (B, 2, 6, 3), ``valid`` (B, 2, 6)), of the distance from the
    hit to the nearest point of hand part k (``part_of_point`` (Nh,)) of both hands' points (B, 2, Nh, 3) -> (B,)."""
    dist = torch.cdist(hit.reshape(-1, NUM_PARTS, 3), both.reshape(-1, *both.shape[2:]))  # (2B, 6, Nh)
    own = part_of_point[None] == torch.arange(NUM_PARTS, device=dist.device)[:, None]  # (6, Nh)
    nearest = dist.masked_fill(~own, float("inf")).amin(-1).reshape(valid.shape)  # (B, 2, 6)
    per_hand = torch.where(valid, nearest, torch.zeros_like(nearest)).sum(-1) / valid.sum(-1).clamp_min(1)
    return per_hand.sum(-1)


# --- SymOpt's contact term: DexGraspNet's E_dis, capped, on fingertip points ----------------------------------------

def e_dis(hands: DualHands, sdf: MeshSDF | MeshSDFSet, pr: torch.Tensor, pl: torch.Tensor, scale: torch.Tensor,
          cap: float, object_index: torch.Tensor | None = None) -> torch.Tensor:
    """Capped contact term (DexGraspNet's E_dis, Wang et al. 2023, Sec. III-B, on each hand's fingertip
    points of ``pr``, ``pl`` (B, N, 3), object ``sdf`` at scales (B,)): sum over fingertip points of their
    distance outside the object, each point counted only while that distance is below ``cap`` (m); 0
    inside (E_pho's side), so it pulls hands back to contact and never through -> (B,).
    ``object_index``: each row's object of a :class:`MeshSDFSet` (see :func:`object_sdf`)."""
    pts = torch.cat((pr.index_select(1, hands.right.fingertip_index), pl.index_select(1, hands.left.fingertip_index)), 1)
    return _capped_sum(object_sdf(sdf, pts, scale, object_index, within=cap), cap)   # beyond the cap: unqueried


def _capped_sum(distance: torch.Tensor, cap: float) -> torch.Tensor:
    """E_dis from signed distances (B, T): each point's distance outside (0 inside), counted only below ``cap``."""
    d = distance.clamp_min(0)
    return row_sum(torch.where(d < cap, d, torch.zeros_like(d)))


def e_pho_dis(hands: DualHands, sdf: MeshSDF | MeshSDFSet, pr: torch.Tensor, pl: torch.Tensor, scale: torch.Tensor,
              cap: float, object_index: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`object_depth` of both hands' points ``torch.cat((pr, pl), 1)`` (B, 2N) (E_pho's per-point depths, Eq. 2)
    and :func:`e_dis` (B,), with each fingertip point queried once: its signed distance within ``cap``
    (:func:`object_sdf` ``within``) gives its E_dis distance and, where it lies in the object's box (the depth
    kernel's own test), its depth; the other points go to the depth kernel alone. The same values and gradients,
    bit for bit, as the two functions apart (tests/test_stream.py), for one mesh query of the points nearest the
    surface instead of two."""
    order, back = hands.fingertip_split
    n_tips = len(hands.right.fingertip_index) + len(hands.left.fingertip_index)
    pts = torch.cat((pr, pl), 1).index_select(1, order)
    tips, rest = pts[:, :n_tips], pts[:, n_tips:]
    sd = object_sdf(sdf, tips, scale, object_index, within=cap)
    depth_tips = (-sd).clamp_min(0)
    if sdf.cull:   # the depth kernel's box test (without it, MeshSDF.depth is this clamp of every point's distance)
        lower, upper = sdf.boxes(len(scale)) if object_index is None else sdf.boxes(object_index)
        q = tips / scale[:, None, None]                  # object_sdf's unit-scale points, the bits it queried
        in_box = ((q >= lower[:, None]) & (q <= upper[:, None])).all(-1)
        depth_tips = torch.where(in_box, depth_tips, torch.zeros_like(sd))
    depth = torch.cat((depth_tips, object_depth(sdf, rest, scale, object_index)), 1).index_select(1, back)
    return depth, _capped_sum(sd, cap)


def e_dis_links(link_distance: torch.Tensor, gap: float, cap: float) -> torch.Tensor:
    """DexGraspNet's capped E_dis (as :func:`e_dis`) on the hand's collision primitives: over the links
    (``link_distance`` (B, L), :func:`~dhagrasp_warp.collision.link_contact_distance`), the distance beyond
    ``gap`` of each link closer than ``cap`` to the object, so links that touch stay touching where the
    simulator holds the object; 0 inside ``gap`` (E_pho's side) -> (B,)."""
    d = link_distance - gap
    return row_sum(torch.where((d > 0) & (link_distance < cap), d, torch.zeros_like(d)))


def fingertip_gap(hands: DualHands, sdf: MeshSDF | MeshSDFSet, pr: torch.Tensor, pl: torch.Tensor,
                  scale: torch.Tensor, object_index: torch.Tensor | None = None) -> torch.Tensor:
    """(B, 10) distance outside the object of each hand's fingertips (the closest sampled point of
    each distal link, 0 when touching or inside): right hand's five, then the left's. A measure, not an
    energy: SymOpt stores its mean as ``tip_gap``. ``object_index``: as in :func:`object_sdf`."""
    gaps = []
    for hand, pts in ((hands.right, pr), (hands.left, pl)):
        tips = hand.fingertip_index
        d = object_sdf(sdf, pts.index_select(1, tips), scale, object_index).clamp_min(0)
        link = hand.point_link[tips]
        gaps += [d[:, link == k].amin(-1) for k in torch.unique(link).tolist()]
    return torch.stack(gaps, -1)


# --- DexGraspNet: E_pen, E_fc, E_dis, E_spen, E_joints (Sec. III-B) -------------------------------------------------

def e_pen_capsules(collision: HandCollision, object_points: torch.Tensor, link_T: torch.Tensor,
                   chunk: int = 256) -> torch.Tensor:
    """DexGraspNet's E_pen (Wang et al. 2023, Sec. III-B): sum over object surface points (B, M, 3) of
    their depth inside the hand's collision primitives (capsules, boxes; link transforms (B, L, 4, 4)) -> (B,).
    The primitive query is :func:`dhagrasp_warp.collision.e_pen`."""
    return e_pen(collision, object_points, link_T, chunk)


def e_pen_spheres(sdf: MeshSDF, y: torch.Tensor, pen_radius: torch.Tensor) -> torch.Tensor:
    """The seed search's surrogate of DexGraspNet's E_pen: sum over spheres (centres ``y`` (B, K, 3),
    radii ``pen_radius`` (K,)) on the collision primitives of max(0, radius - sdf(centre)) -> (B,)."""
    closest, normal = sdf.closest(y.detach())
    # signed distance of the sphere centres: side from the closest face's normal, value differentiable
    delta = y - closest
    side = torch.where((delta * normal).sum(-1) < 0, -1.0, 1.0)
    depth = (pen_radius - side * (delta.square().sum(-1) + 1e-12).sqrt()).clamp_min(0)
    return depth.sum(-1)


def force_closure(x: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """DexGraspNet's E_fc (Wang et al. 2023, Sec. III-B): |G n|^2 = |sum_i n_i|^2 + |sum_i x_i x n_i|^2, unit normal
    forces with zero net wrench, for contacts x (..., n, 3) (about the object origin), unit normals n -> (...)."""
    return n.sum(-2).square().sum(-1) + torch.cross(x, n, dim=-1).sum(-2).square().sum(-1)


def contact_distance(x: torch.Tensor, closest: torch.Tensor) -> torch.Tensor:
    """Distance (..., n) of contacts x to their closest object points (DexGraspNet's E_dis is its sum over
    the contacts): |x - closest|, with a finite gradient at 0 (``MeshSDF.unsigned``'s gradient)."""
    return ((x - closest).square().sum(-1) + 1e-12).sqrt()


def joint_violation(hand: ShadowHand, joints: torch.Tensor) -> torch.Tensor:
    """DexGraspNet's E_joints (Wang et al. 2023, Sec. III-B) = sum of max(0, q - upper) + max(0, lower - q),
    (B, 22) -> (B,)."""
    return ((joints - hand.joint_upper).clamp_min(0) + (hand.joint_lower - joints).clamp_min(0)).sum(-1)


def self_penetration(x: torch.Tensor, s: Spheres) -> torch.Tensor:
    """DexGraspNet's E_spen (Wang et al. 2023, Sec. III-B) on spheres: sum over checked sphere pairs of
    max(0, r_i + r_j - |c_i - c_j|), centres x (B, K, 3) -> (B,)."""
    overlap = (s.radius[:, None] + s.radius[None, :] - torch.cdist(x, x)).clamp_min(0)
    return (overlap * s.pair_mask).sum((1, 2))

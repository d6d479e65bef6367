"""Squeeze poses: the grasp's joints moved so that every contact link presses ``depth`` into the object.

DexGraspNet validates a grasp by driving the hand to a "squeeze" target and DexGraspBench stores a
pregrasp, a grasp and a squeeze joint target per grasp. For each hand of a grasp (wrist fixed):

- the hand surface is the visual mesh of every link (its vertices, placed by the forward kinematics
  :meth:`~dhagrasp_warp.hand.ShadowHand.link_frames`); a link's *closest point* is its vertex of
  smallest signed distance to the object (negative inside), from the project's Warp mesh kernel
  (:class:`~dhagrasp_warp.energies.MeshSDF`, unit-scale mesh: ``sdf_s(p) = s sdf_1(p / s)``);
- a link is a *contact link* when that distance is below ``reach``;
- its closest point ``x_l`` should move ``depth`` along ``-n_l``, the inward normal of the object's
  closest surface point (:meth:`MeshSDF.closest`); motion along the surface is free, so each contact
  link gives one row ``-n_l^T J_l dq = depth`` with ``J_l = d x_l / d theta`` the point Jacobian of the
  22 joints (:meth:`ShadowHand.point_jacobians`: each hinge's axis times its lever arm, float64);
- ``dq`` is the minimum-norm least-squares solution of those rows (pseudo-inverse, one linear step),
  and the squeezed joints ``theta + dq`` are clipped to the joint limits. Directions of joint motion
  that move the contact points less than ``min_lever`` (5 mm) per radian (singular values of the rows
  below it) are left out: a contact point near its joint's axis would otherwise ask for radians to
  move 1 mm (on 60 SymOpt demo pairs the largest step fell from 2.45 rad to 0.05 rad, the median
  0.017 rad unchanged).

The same construction, on the simulator's collision primitives with MuJoCo's point Jacobians, is
``dhagrasp_warp.sim.squeeze`` (the reference the tests compare against). Batched over grasps; no files.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .energies import CULL_SLACK, MeshSDF
from .hand import ShadowHand
from .pose import JOINTS, POSE_DIM

DEPTH = 1e-3  # DexGraspNet's squeeze depth [m]
REACH = 1e-2  # links closer to the object than this are contact links [m]
MIN_LEVER = 5e-3  # smallest singular value of the contact rows used [m / rad]


@dataclass
class ContactLinks:
    """Per grasp and link (N, L): contact flag, closest point (world), inward object normal there."""

    contact: torch.Tensor  # (N, L) bool: the link's closest point is within ``reach`` of the object
    point: torch.Tensor  # (N, L, 3) float64, the link's vertex of smallest signed distance
    inward: torch.Tensor  # (N, L, 3) float64, minus the unit normal of the object's closest face
    distance: torch.Tensor  # (N, L) float64 signed distance of ``point`` (negative inside); of a link beyond
    #                         ``reach``, at least ``reach`` (1e6 m times the scale where the object's box or grid
    #                         proves all its vertices farther: MeshSDF.near), its point one of its vertices


def _poses(hand: ShadowHand, pose, scale):
    pose = torch.as_tensor(pose, device=hand.device).to(torch.float64)
    if pose.ndim != 2 or pose.shape[1] != POSE_DIM:
        raise ValueError(f"poses must be (N, {POSE_DIM}), got {tuple(pose.shape)}")
    s = torch.as_tensor(scale, dtype=torch.float64, device=hand.device).expand(pose.shape[0])
    if not bool(torch.isfinite(pose).all()) or not bool((s > 0).all()):
        raise ValueError("squeeze needs finite poses and positive scales")
    return pose, s


@torch.no_grad()
def contact_links(hand: ShadowHand, obj_sdf: MeshSDF, pose, scale, reach: float = REACH) -> ContactLinks:
    """The contact links of grasps ``pose`` (N, 31) of ``hand`` on ``obj_sdf`` scaled by ``scale``."""
    pose, s = _poses(hand, pose, scale)
    n, L = pose.shape[0], hand.n_links
    verts, _ = hand.mesh(pose.to(hand.dtype))                                     # (N, V, 3)
    # only distances below ``reach`` matter: the vertices the object's box or grid proves farther are not queried
    radius = (reach * (1.0 + CULL_SLACK) / s).to(hand.dtype)
    sd = s[:, None] * obj_sdf.near((verts.double() / s[:, None, None]).to(hand.dtype), radius).double()  # (N, V)
    link = hand.vertex_link.expand(n, -1)
    best = torch.full((n, L), float("inf"), dtype=torch.float64, device=hand.device)
    best = best.scatter_reduce(1, link, sd, reduce="amin")                          # (N, L)
    V = sd.shape[1]
    index = torch.where(sd == best.gather(1, link), torch.arange(V, device=hand.device).expand(n, -1), V)
    vid = torch.full((n, L), V, dtype=torch.long, device=hand.device).scatter_reduce(1, link, index, reduce="amin")
    point = torch.gather(verts.double(), 1, vid[..., None].expand(-1, -1, 3))      # (N, L, 3)
    _, normal = obj_sdf.closest((point / s[:, None, None]).to(hand.dtype))
    return ContactLinks(best < reach, point, -normal.double(), best)


def point_jacobians(hand: ShadowHand, pose, point: torch.Tensor) -> torch.Tensor:
    """d x / d theta (N, L, 3, 22): how world point ``point[:, l]``, fixed to link l, moves with the
    22 joint angles at ``pose`` (N, 31), wrist fixed, in float64 (:meth:`ShadowHand.point_jacobians`: each hinge's
    axis times its lever arm; the same numbers as torch autograd of the forward kinematics, to rounding)."""
    pose = torch.as_tensor(pose, device=hand.device).to(torch.float64)
    return hand.point_jacobians(pose, point.to(torch.float64))


def squeeze_hand(hand: ShadowHand, obj_sdf: MeshSDF, pose, scale, depth: float = DEPTH,
                 reach: float = REACH, min_lever: float = MIN_LEVER) -> torch.Tensor:
    """(N, 31) float64 squeeze poses of one hand's grasps ``pose`` (N, 31) on the object ``obj_sdf``
    scaled by ``scale`` (N,) or a number; translation and rotation are returned unchanged."""
    if not depth >= 0 or not reach > 0 or not min_lever >= 0:
        raise ValueError(f"squeeze needs depth >= 0, reach > 0 and min_lever >= 0, got depth={depth}, "
                         f"reach={reach}, min_lever={min_lever}")
    pose, s = _poses(hand, pose, scale)
    if pose.shape[0] == 0 or depth == 0:
        return pose.clone()
    c = contact_links(hand, obj_sdf, pose, s, reach)
    J = point_jacobians(hand, pose, c.point)                                        # (N, L, 3, 22)
    rows = (c.inward[..., None] * J).sum(-2) * c.contact[..., None]                 # u_l^T J_l, (N, L, 22)
    pinv = torch.linalg.pinv(rows, atol=min_lever) if min_lever > 0 else torch.linalg.pinv(rows)
    dq = (pinv @ (depth * c.contact.double())[..., None])[..., 0]                   # minimum norm
    out = pose.clone()
    out[:, JOINTS] = torch.clamp(pose[:, JOINTS] + dq, hand.joint_lower.double(), hand.joint_upper.double())
    return out


def squeeze_pairs(hands_or_hand, obj_sdf: MeshSDF, right_pose, left_pose, scale, depth: float = DEPTH,
                  reach: float = REACH, min_lever: float = MIN_LEVER):
    """Squeeze poses (N, 31) of both hands of grasps (``left_pose`` None: single-hand grasps).

    ``hands_or_hand``: a :class:`~dhagrasp_warp.dual_hands.DualHands` (``.right``, ``.left``) or a
    right :class:`ShadowHand` (its mirrored left hand is built when ``left_pose`` is given);
    ``obj_sdf``: the object's unit-scale mesh, grasp k's object is it times ``scale[k]``.
    Returns ``(right_squeeze, left_squeeze)`` as float64 tensors (``left_squeeze`` None without a left pose).
    """
    if isinstance(hands_or_hand, ShadowHand):
        right = hands_or_hand
        left = None if left_pose is None else ShadowHand(
            "left", device=right.device, n_surface_points=right.n_surface_points, dtype=right.dtype)
    else:
        right, left = hands_or_hand.right, hands_or_hand.left
    if right.side != "right" or (left is not None and left.side != "left"):
        raise ValueError("squeeze_pairs needs a right hand and a left hand")
    r = squeeze_hand(right, obj_sdf, right_pose, scale, depth, reach, min_lever)
    l = None if left_pose is None else squeeze_hand(left, obj_sdf, left_pose, scale, depth, reach, min_lever)
    return r, l

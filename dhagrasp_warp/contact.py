"""The dual-hand contact representation (DHAGrasp Sec. IV-A): contact map, part map, affordance
directions, per hand, batched over grasps on the Warp distance kernels.

For a hand posed in the object frame and N object surface points p_i with outward normals n_i:

- contact map C (DHAGrasp Sec. IV-A, ContactOpt/ContactGen style): the nearest point h_i of the hand
  surface (exact closest point on the link meshes, one BVH query per link) is measured against a
  short capsule axis along the normal, the segment p_i + s n_i with s in [-bottom, top]; with d_i the
  distance from h_i to that segment and r the capsule radius, c_i = clamp(r / d_i, 0, 1). Object
  points inside the hand (winding number, :class:`~dhagrasp_warp.energies.HandSDF`) have c_i = 1;
  points farther than ``reach`` from the hand have c_i = 0.
- part map P (N x 7): one-hot of the hand part (thumb, index, middle, ring, little, palm) that
  owns h_i where c_i >= ``threshold``, else the seventh class, none.
- affordance directions D (6 x 3) and mask M (6,): unit vectors from the object point-cloud centre
  (mean of the N points) to the contact-weighted centre of each part's contact points; zero and
  False for a part without contact.

Nothing here is differentiable: the representation is a label for learning, not an energy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import warp as wp

from .energies import HandSDF
from .pose import POSE_DIM
from .kernels.hand_nearest import nearest_hand_point_kernel
from .warp_torch import warp_stream

NUM_PARTS = 6  # HandPart: thumb, index, middle, ring, little, palm
NO_PART = NUM_PARTS  # the part map's seventh class: no contact


@dataclass(frozen=True)
class ContactConfig:
    """Contact-map settings (metres); see the module docstring."""

    radius: float = 2.0e-3  # capsule radius r
    top: float = 0.5e-3  # capsule axis end outside the surface, along the normal
    bottom: float = 1.5e-3  # capsule axis end inside the surface
    threshold: float = 0.5  # part map: in contact where c >= threshold (d <= r / threshold)
    reach: float = 0.05  # nearest-hand-point search radius; c = 0 beyond

    def __post_init__(self):
        for name in ("radius", "reach", "threshold"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ContactConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.top < 0 or self.bottom < 0:
            raise ValueError(f"ContactConfig.top and .bottom must be >= 0, got {self.top}, {self.bottom}")
        if self.threshold > 1:
            raise ValueError(f"ContactConfig.threshold must be <= 1 (c lies in [0, 1]), got {self.threshold}")

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class HandContact:
    """One hand's contact representation for B grasps on N object points."""

    contact: torch.Tensor  # (B, N) C, in [0, 1]
    part: torch.Tensor  # (B, N) int64 hand part in contact, NO_PART (6) where none
    directions: torch.Tensor  # (B, 6, 3) D, unit or zero
    mask: torch.Tensor  # (B, 6) bool M, the part touches the object
    distance: torch.Tensor  # (B, N) distance from each point to the hand surface (inf beyond reach)

    @property
    def part_map(self) -> torch.Tensor:
        """P as (B, N, 7) one-hot float (last class: no contact)."""
        return torch.nn.functional.one_hot(self.part, NUM_PARTS + 1).to(self.contact.dtype)


def _check(x, name: str, shape: tuple, device: torch.device) -> torch.Tensor:
    """Validate a float tensor of ``shape`` (None: any size) on ``device`` before any launch."""
    if not isinstance(x, torch.Tensor) or not x.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point torch.Tensor, got {type(x).__name__}")
    if x.dim() != len(shape) or any(s is not None and s != xs for s, xs in zip(shape, x.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(x.shape)}")
    if x.device != device:
        raise ValueError(f"{name}: tensor is on {x.device} but the hand lives on {device}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: contains NaN or inf")
    return x


def affordance_directions(points: torch.Tensor, contact: torch.Tensor, part: torch.Tensor,
                          eps: float = 1.0e-9) -> tuple[torch.Tensor, torch.Tensor]:
    """D and M (DHAGrasp Sec. IV-A) from points (B, N, 3), contact (B, N) and part (B, N).

    D[b, k] is the unit vector from the mean of points[b] to the contact-weighted centre of the
    points with part k; zero, with M[b, k] False, where part k has no contact (or its centre
    coincides with the object centre within ``eps``).
    """
    w = torch.nn.functional.one_hot(part, NUM_PARTS + 1)[..., :NUM_PARTS].to(points.dtype) * contact[..., None]
    total = w.sum(dim=1)  # (B, 6)
    centre = torch.einsum("bnk,bnd->bkd", w, points) / total.clamp_min(1e-30)[..., None]
    offset = centre - points.mean(dim=1, keepdim=True)
    length = offset.norm(dim=-1)
    mask = (total > 0) & (length > eps)
    directions = torch.where(mask[..., None], offset / length.clamp_min(eps)[..., None], torch.zeros_like(offset))
    return directions, mask


class ContactModel:
    """Contact representation of one hand (a :class:`~dhagrasp_warp.hand.ShadowHand`, either side).

    Builds the per-link Warp meshes once (``hand_sdf`` may pass an existing
    :class:`~dhagrasp_warp.energies.HandSDF` of the same hand to share them).
    """

    def __init__(self, hand, cfg: ContactConfig = ContactConfig(), hand_sdf: HandSDF | None = None):
        self.hand = hand
        self.cfg = cfg
        self.hsdf = hand_sdf if hand_sdf is not None else HandSDF(hand.link_meshes, device=hand.device)
        if self.hsdf.num_links != hand.n_links:
            raise ValueError(f"hand_sdf has {self.hsdf.num_links} links but the hand has {hand.n_links}")
        self.device = self.hsdf.device
        self.link_part = torch.tensor(hand.link_parts, dtype=torch.long, device=self.device)

    def nearest(self, points: torch.Tensor, link_T: torch.Tensor):
        """Closest hand-surface points (B, N, 3), distances (B, N) (inf beyond reach) and links
        (B, N) (-1 beyond reach) of world points (B, N, 3) for link transforms (B, L, 4, 4)."""
        B, N = points.shape[:2]
        p = points.to(torch.float32).contiguous()
        T = link_T.to(torch.float32).contiguous()
        closest = torch.empty_like(p)
        dist = torch.empty(B, N, dtype=torch.float32, device=self.device)
        link = torch.empty(B, N, dtype=torch.int32, device=self.device)
        links = self.hsdf.links
        if B * N:
            wp.launch(nearest_hand_point_kernel, dim=(B, N),
                      inputs=[links.ids, links.lower, links.upper, float(self.cfg.reach),
                              wp.from_torch(p, dtype=wp.vec3), wp.from_torch(T, dtype=wp.mat44)],
                      outputs=[wp.from_torch(closest, dtype=wp.vec3), wp.from_torch(dist), wp.from_torch(link)],
                      device=self.hsdf.wp_device, stream=warp_stream(self.device))
        link = link.long()
        dist = torch.where(link >= 0, dist, torch.full_like(dist, float("inf")))
        return closest, dist, link

    @torch.no_grad()
    def __call__(self, pose: torch.Tensor, points: torch.Tensor, normals: torch.Tensor) -> HandContact:
        """The representation of B grasps ``pose`` (B, 31) on object points (B, N, 3) or (N, 3)
        with unit outward normals of the same shape, all in the object frame (metres)."""
        pose = _check(pose, "pose", (None, POSE_DIM), self.device)
        B = pose.shape[0]
        if isinstance(points, torch.Tensor) and points.dim() == 2:
            points = points.expand(B, *points.shape)
        if isinstance(normals, torch.Tensor) and normals.dim() == 2:
            normals = normals.expand(B, *normals.shape)
        points = _check(points, "points", (B, None, 3), self.device)
        normals = _check(normals, "normals", tuple(points.shape), self.device)
        p = points.to(torch.float32).contiguous()
        n = normals.to(torch.float32)
        link_T = self.hand.link_transforms(pose.to(self.hand.dtype)).to(torch.float32).contiguous()
        closest, dist, link = self.nearest(p, link_T)
        cfg = self.cfg
        delta = closest - p
        along = (delta * n).sum(-1).clamp(-cfg.bottom, cfg.top)
        d_axis = (delta - along[..., None] * n).norm(dim=-1)
        c = (cfg.radius / d_axis.clamp_min(1e-12)).clamp(max=1.0)
        inside = self.hsdf.depth(p, link_T) > 0
        c = torch.where(inside, torch.ones_like(c), torch.where(link >= 0, c, torch.zeros_like(c)))
        part = torch.where((c >= cfg.threshold) & (link >= 0), self.link_part[link.clamp_min(0)],
                           torch.full_like(link, NO_PART))
        directions, mask = affordance_directions(p, c, part)
        return HandContact(contact=c, part=part, directions=directions, mask=mask, distance=dist)


def dual_contact(right: ContactModel, left: ContactModel, right_pose: torch.Tensor, left_pose: torch.Tensor,
                 points: torch.Tensor, normals: torch.Tensor) -> tuple[HandContact, HandContact]:
    """(C_r, P_r, D_r, M_r) and (C_l, P_l, D_l, M_l) of B dual-hand grasps on the same points."""
    if right.hand.side != "right" or left.hand.side != "left":
        raise ValueError(f"dual_contact: expected a right and a left hand, got {right.hand.side!r} "
                         f"and {left.hand.side!r}")
    return right(right_pose, points, normals), left(left_pose, points, normals)

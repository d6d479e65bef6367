"""The two searches of the seed synthesiser (docs/seed.md compares them) and their settings.

- ``adam_search`` (default): Adam on the pose, contacts by annealed Metropolis switching.
- ``anneal``: DexGraspNet's coupled gradient-step-and-switch proposals under a falling temperature.

Both minimise :class:`dhagrasp_warp.seed_energy.SeedEnergy`; :mod:`dhagrasp_warp.seed` runs them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch

from .pose import JOINTS
from .seed_energy import SeedEnergy


@dataclass(frozen=True)
class SeedConfig:
    """Settings of one seed run (lengths in metres, angles in radians)."""

    batch: int = 32                  # hands optimised together per object and round
    batch_objects: int = 1           # objects seeded together in one batch (consecutive, in the given order);
                                     # other values give other grasps (one random stream a batch)
    steps: int = 300                 # search steps per round (DexGraspNet: 6000)
    method: str = "adam"             # "adam" or "anneal" (DexGraspNet's coupled MALA-like steps)
    n_contacts: int = 4
    lr: float = 5e-3                 # adam: first learning rate, cosine decay to lr_end
    lr_end: float = 1e-4
    step_size: float = 5e-3          # anneal: first step in units of the running gradient RMS
    step_decay: float = 0.95 ** 120  # anneal: last / first step size (DexGraspNet's over 6000)
    rms_decay: float = 0.98
    temperature: float = 18.0
    temperature_decay: float = 0.95 ** 200  # last / first temperature (DexGraspNet's over 6000)
    switch_probability: float = 0.5  # per contact and proposal
    switch_proposals: int = 8        # adam: contact-switch proposals per step
    switch_scale: float = 5e-3       # adam: new contacts drawn with weight exp(-distance / scale)
    standoff: tuple[float, float] = (0.02, 0.05)  # grasp pocket to hull surface at the start
    cone: float = math.radians(20.0)              # jitter of the approach direction
    joint_jitter: float = 0.1
    max_pen: float = 1e-3            # keep: DexGraspNet's E_pen (sum of depths, m)
    max_dis: float = 5e-3            # keep: E_dis (sum over contacts, m)
    max_fc: float = 0.5              # keep: E_fc (ours, as max_spen; inf for DexGraspNet's rule, docs/seed.md)
    max_spen: float = 2e-3           # keep: E_spen (sum of sphere overlaps, m)
    object_points: int = 2000        # object surface samples for the E_pen measure
    min_kept: int = 0                # restart with a new batch until this many are kept ...
    max_rounds: int = 1              # ... or this many rounds ran
    seed: int = 0

    def to_json(self) -> dict:
        return asdict(self)


def _schedule(config: SeedConfig, k: int) -> tuple[float, float]:
    """Temperature and step size of step k: geometric from the first to the last value."""
    f = k / max(config.steps, 1)
    return (config.temperature * config.temperature_decay ** f,
            config.step_size * config.step_decay ** f)


def _switch(energy: SeedEnergy, contacts, config: SeedConfig, g: torch.Generator):
    """Each contact replaced by a random candidate with ``switch_probability``."""
    new = torch.randint(len(energy.candidates.link), contacts.shape, generator=g, device=contacts.device)
    switch = torch.rand(contacts.shape, generator=g, device=contacts.device) < config.switch_probability
    return torch.where(switch, new, contacts)


def _metropolis(e, new_e, T: float, g: torch.Generator) -> torch.Tensor:
    """Accept (B,) with probability min(1, exp((e - new_e) / T))."""
    return torch.rand(e.shape, generator=g, device=e.device) < torch.exp((e - new_e) / T)


def _energy_and_grad(energy: SeedEnergy, pose, contacts):
    pose = pose.detach().requires_grad_(True)
    e = energy.total(energy.terms(pose, contacts))
    (grad,) = torch.autograd.grad(e.sum(), pose)
    return e.detach(), grad


def anneal(energy: SeedEnergy, pose, contacts, config: SeedConfig, g: torch.Generator, progress=None):
    """DexGraspNet's search: each step proposes pose - s_k grad / (rms + 1e-6) (rms the running
    RMS of the gradient over the batch) together with switched contacts, and accepts both per hand
    by the Metropolis rule at temperature T_k. Returns the final poses and contacts."""
    e, grad = _energy_and_grad(energy, pose, contacts)
    rms2 = grad.square().mean(0)
    for k in range(config.steps):
        T, s = _schedule(config, k)
        rms2 = config.rms_decay * rms2 + (1 - config.rms_decay) * grad.square().mean(0)
        new_pose = pose - s * grad / (rms2.sqrt() + 1e-6)
        new_contacts = _switch(energy, contacts, config, g)
        new_e, new_grad = _energy_and_grad(energy, new_pose, new_contacts)
        accept = _metropolis(e, new_e, T, g)
        pose = torch.where(accept[:, None], new_pose, pose)
        contacts = torch.where(accept[:, None], new_contacts, contacts)
        e = torch.where(accept, new_e, e)
        grad = torch.where(accept[:, None], new_grad, grad)
        if progress is not None:
            progress(1)
    return pose, contacts


def adam_search(energy: SeedEnergy, pose, contacts, config: SeedConfig, g: torch.Generator, progress=None):
    """Adam on the pose (learning rate ``lr`` -> ``lr_end``, cosine; joints projected onto their
    limits) with the contacts chosen by annealed Metropolis switching: every step draws
    ``switch_proposals`` contact sets (each contact switched with ``switch_probability`` to a
    candidate drawn with weight exp(-distance to the object / ``switch_scale``), uniformly if that
    is 0), scores them on E_fc + w_dis E_dis from one query of all candidates (no gradient), and
    runs them through the Metropolis rule at temperature T_k one after the other. Returns the
    final poses and contacts."""
    hand = energy.hand
    B, n = contacts.shape
    pose = pose.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([pose], lr=config.lr)
    for k in range(config.steps):
        T, _ = _schedule(config, k)
        frames = hand.link_frames(pose)
        terms = energy.terms_at(frames, pose, contacts)
        opt.zero_grad()
        energy.total(terms).sum().backward()
        with torch.no_grad():
            frames = tuple(f.detach() for f in frames)
            state = energy.candidate_state(frames)
            P = config.switch_proposals
            if config.switch_scale > 0:
                w = torch.exp(-(state[2] - state[2].amin(1, keepdim=True)) / config.switch_scale)
                new = torch.multinomial(w, P * n, replacement=True, generator=g).reshape(B, P, n)
            else:
                new = torch.randint(len(energy.candidates.link), (B, P, n), generator=g, device=pose.device)
            switch = torch.rand(B, P, n, generator=g, device=pose.device) < config.switch_probability
            proposals = torch.where(switch, new, contacts[:, None])
            proposal_e = energy.contact_energy_of(state, proposals)
            e = energy.contact_energy_of(state, contacts[:, None])[:, 0]
            for j in range(config.switch_proposals):
                accept = _metropolis(e, proposal_e[:, j], T, g)
                contacts = torch.where(accept[:, None], proposals[:, j], contacts)
                e = torch.where(accept, proposal_e[:, j], e)
        opt.param_groups[0]["lr"] = config.lr_end + 0.5 * (config.lr - config.lr_end) * (
            1 + math.cos(math.pi * k / config.steps))
        opt.step()
        with torch.no_grad():
            pose[:, JOINTS] = torch.maximum(torch.minimum(pose[:, JOINTS], hand.joint_upper), hand.joint_lower)
        if progress is not None:
            progress(1)
    return pose.detach(), contacts


SEARCH = {"adam": adam_search, "anneal": anneal}

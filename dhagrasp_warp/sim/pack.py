"""Which trials share a batched model: packing the grasps of many objects and scales into batches.

Validation (:mod:`.validate`) cuts a run's grasps into batches, one Newton model each: with
``pack="objects"`` consecutive grasps of any objects and scales fill every model to ``max_worlds``
worlds, with ``pack="object"`` each (object, scale) group is chunked on its own, with ``pack="groups"``
(``DEFAULT_PACK``) the groups of at least half a model are chunked on their own and the smaller ones packed.
A backend that simulates one object per call (``packs_objects`` False, MuJoCo C) always runs per object. The
worlds of a packed model hold different objects through :class:`~.scene.BatchedScene`'s list of
geometries (``TrialBatch.object_index``). See docs/validation.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backends import get_backend
from .scene import TrialBatch

PACKS = ("objects", "object", "groups")  # any objects and scales / one per object and scale / large groups alone
# the default packing: on one H100 (2026-12-25) the sample's 14,724 trials ran 1.10-1.16x faster end to end than
# with "objects" (fewer and one-object builds; docs/performance.md), and at DexGraspNet's ~10,400 trials an (object,
# scale) group nearly every model is one object's
DEFAULT_PACK = "groups"


@dataclass
class BatchSegment:
    """Grasps ``positions`` of set ``set_index`` at one scale, the worlds ``first_world:`` of a batch."""

    set_index: int
    scale: float
    positions: np.ndarray  # positions in the set (into its poses)
    first_world: int = 0


def plan_batches(sets: list, per_grasp: int, max_worlds: int,
                 pack: str = DEFAULT_PACK) -> list[list[BatchSegment]]:
    """The batches of a validation run, each a list of segments (one object and scale each), in
    dataset order: object, then scale (ascending), then grasp. ``pack="objects"``: the grasps are
    cut into consecutive batches of ``max_worlds // per_grasp`` grasps across objects, scales and
    hull counts (one model per batch; :func:`~.scene.padded_hulls`); ``"object"``: every (object,
    scale) group is split on its own into about equal chunks of at most ``max_worlds`` trials (one
    model per chunk); ``"groups"``: a group of at least ``max_worlds // 2`` trials is chunked on its own as with
    "object" (a model of one object and scale: Newton's MuJoCo conversion converts one world of it, not every
    world's meshes), the smaller groups between them packed as with "objects" (a packed batch ends where a large
    group begins, so the batches stay in dataset order). Single-hand and dual-hand sets never share a batch
    (their worlds differ in structure). ``sets``: :class:`~.validate.GraspSet` objects (their ``scale`` and
    ``left_pose`` are read)."""
    if pack not in PACKS:
        raise ValueError(f"unknown pack {pack!r}; expected one of {PACKS}")
    groups = [(i, float(scale), np.flatnonzero(gs.scale == scale))
              for i, gs in enumerate(sets) for scale in np.unique(gs.scale)]
    if pack == "object":
        return [[BatchSegment(i, scale, chunk)] for i, scale, rows in groups
                for chunk in _chunks(rows, per_grasp, max_worlds)]
    cap = max_worlds // per_grasp
    batches, current, room = [], [], cap
    for i, scale, rows in groups:
        first = None if not current else current[0].set_index
        alone = pack == "groups" and large_group(len(rows) * per_grasp, max_worlds)
        # a large group ends the packed batch before it; one- and two-hand worlds differ in structure: never one model
        if current and (alone or (sets[i].left_pose is None) != (sets[first].left_pose is None)):
            batches.append(current)
            current, room = [], cap
        if alone:
            batches += [[BatchSegment(i, scale, chunk)] for chunk in _chunks(rows, per_grasp, max_worlds)]
            continue
        while len(rows):
            take, rows = rows[:room], rows[room:]
            current.append(BatchSegment(i, scale, take, (cap - room) * per_grasp))
            room -= len(take)
            if room == 0:
                batches.append(current)
                current, room = [], cap
    if current:
        batches.append(current)
    return batches


def large_group(trials: int, max_worlds: int) -> bool:
    """Whether an (object, scale) group of ``trials`` gets models of its own with ``pack="groups"``: half a model."""
    return trials >= max_worlds // 2


def _chunks(rows: np.ndarray, per_grasp: int, max_worlds: int) -> list[np.ndarray]:
    """One (object, scale) group's grasp rows in about equal chunks of at most ``max_worlds`` trials."""
    return np.array_split(rows, int(np.ceil(len(rows) * per_grasp / max_worlds)))


def effective_pack(pack: str, backend: str) -> str:
    """The packing a run really uses: ``pack``, or "object" for a backend that takes one object per call."""
    if pack not in PACKS:
        raise ValueError(f"unknown pack {pack!r}; expected one of {PACKS}")
    return pack if getattr(get_backend(backend), "packs_objects", False) else "object"


def concatenate(batches: list[TrialBatch]) -> TrialBatch:
    """The worlds of ``batches`` one after another, as one batch (object_index not carried)."""
    if len(batches) == 1:
        return batches[0]
    cat = lambda name: (None if getattr(batches[0], name) is None  # noqa: E731
                        else np.concatenate([getattr(b, name) for b in batches]))
    return TrialBatch(cat("right_pose"), cat("left_pose"), cat("gravity_dir"), cat("friction"),
                      cat("right_target"), cat("left_target"))

"""Resumable training runs: everything an epoch loop needs to go on after a kill, in one file.

The file holds the run's settings, the epochs done and their loss history, the state of the model,
optimiser and scheduler, and the random-number state (the run's generator and torch's global one),
so that on the CPU a resumed run reproduces the uninterrupted one exactly. It is written atomically.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from .dataset import _atomic_write

FORMAT = "dhagrasp-warp-training-state"


class TrainingState:
    """Saves and restores ``parts`` (objects with ``state_dict``) and ``generator`` at ``path``.

    ``settings`` (JSON-like) must match on resume; a run continues from the saved epoch."""

    def __init__(self, path: str | Path, settings: dict, generator: torch.Generator, every_minutes: float = 5.0,
                 **parts):
        self.path, self.settings, self.generator, self.parts = Path(path), settings, generator, parts
        self.every_s = 60.0 * every_minutes
        self._last = time.perf_counter()

    def save(self, history: list[dict]) -> None:
        """Write the state after ``len(history)`` epochs."""
        state = {"format": FORMAT, "settings": self.settings, "history": history, "generator": self.generator.get_state(),
                 "torch_rng": torch.get_rng_state(),
                 "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
                 **{k: v.state_dict() for k, v in self.parts.items()}}
        _atomic_write(self.path, lambda f: torch.save(state, f))
        self._last = time.perf_counter()

    def save_if_due(self, history: list[dict]) -> None:
        if time.perf_counter() - self._last >= self.every_s:
            self.save(history)

    def load(self) -> list[dict]:
        """Restore everything from ``path``; returns the history of the epochs done."""
        try:
            state = torch.load(self.path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises several types for damaged files
            raise ValueError(f"{self.path}: unreadable training state ({type(e).__name__}: {e})") from e
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"{self.path}: not a training state file ({FORMAT}) to resume from")
        if state["settings"] != self.settings:
            diff = sorted(k for k in set(state["settings"]) | set(self.settings)
                          if state["settings"].get(k) != self.settings.get(k))
            raise ValueError(f"{self.path}: saved with other settings ({', '.join(diff)} differ); "
                             "resume with the same settings or start a new run")
        for k, v in self.parts.items():
            v.load_state_dict(state[k])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        if state["cuda_rng"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        return state["history"]

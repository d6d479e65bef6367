"""Training runs: everything an epoch loop needs to go on after a kill, in one file, and the
per-epoch loss history as a CSV table and a plot (:func:`write_loss_history`).

The state file holds the run's settings, the epochs done and their loss history, the state of the model,
optimiser and scheduler, and the random-number state (the run's generator and torch's global one),
so that on the CPU a resumed run reproduces the uninterrupted one exactly. It is written atomically.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from .store.atomic import atomic_write, atomic_write_text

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
        atomic_write(self.path, lambda f: torch.save(state, f))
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


def write_loss_history(history: list[dict], stem: str | Path, curves: dict[str, str], title: str) -> None:
    """``STEM.csv``: every term of every epoch (``history``'s dicts, one row each); ``STEM.png``: the
    terms named in ``curves`` (key -> legend label) against the epoch, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stem = Path(stem)
    keys = list(history[0])
    atomic_write_text(stem.with_name(stem.name + ".csv"), ",".join(keys) + "\n" + "".join(
        ",".join(f"{h[k]:.6g}" for k in keys) + "\n" for h in history))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    epochs = [h["epoch"] for h in history]
    for key, label in curves.items():
        ax.plot(epochs, [h[key] for h in history], label=label)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean loss over the epoch")
    ax.set_title(title)
    ax.legend(fontsize="small")
    fig.tight_layout()
    atomic_write(stem.with_name(stem.name + ".png"), lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)

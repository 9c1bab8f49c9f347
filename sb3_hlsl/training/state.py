"""Pieces of the trainer's state: a phase's state, undo points, generators as plain values, frozen copies."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.training.beta import BetaMode

__all__ = ["PhaseState", "UndoPoint", "frozen_copy", "rng_from_tensors", "rng_to_tensors"]


@dataclass
class PhaseState:
    """State that lives across the iterations of one phase."""

    optimizer: torch.optim.Optimizer
    old_model: SkillHierarchy | None = None
    pending: TrajectoryBatch | None = None  # level 1: the data of the next training call
    pending_epochs: int = 0
    beta_mode: BetaMode = "logistic"
    first_data_seconds: float = 0.0  # level 1: time spent on the pending first data before the iteration began


@dataclass
class UndoPoint:
    """What an undone iteration restores: the trained level's weights, the optimiser, the pending data."""

    level: int
    weights: dict[str, Tensor]
    optimizer: dict[str, Any]
    pending: TrajectoryBatch | None
    pending_epochs: int
    beta_mode: BetaMode
    reset_batch: TrajectoryBatch | None

    @classmethod
    def take(
        cls, hierarchy: SkillHierarchy, level: int, state: PhaseState | None, reset_batch: TrajectoryBatch | None
    ) -> UndoPoint:
        """The undo point of an iteration about to train ``level`` (copies of what training changes)."""
        assert state is not None, "an undo point is taken inside a phase"
        return cls(
            level=level,
            weights={k: v.detach().clone() for k, v in hierarchy.level_module(level).state_dict().items()},
            optimizer=copy.deepcopy(state.optimizer.state_dict()),
            pending=state.pending, pending_epochs=state.pending_epochs, beta_mode=state.beta_mode,
            reset_batch=reset_batch,
        )

    def restore(self, hierarchy: SkillHierarchy, state: PhaseState | None) -> TrajectoryBatch | None:
        """Put the weights, optimiser and pending data back; returns the reset-rollout cache to restore."""
        assert state is not None, "an undo point is restored inside its phase"
        hierarchy.level_module(self.level).load_state_dict(self.weights)
        state.optimizer.load_state_dict(self.optimizer)
        state.pending, state.pending_epochs, state.beta_mode = self.pending, self.pending_epochs, self.beta_mode
        return self.reset_batch


def frozen_copy(hierarchy: SkillHierarchy) -> SkillHierarchy:
    """A deep copy in eval mode with no gradients: the "old model" of warm-ups and bootstrapping."""
    old = copy.deepcopy(hierarchy)
    old.eval()
    for p in old.parameters():
        p.requires_grad_(False)
    return old


def rng_to_tensors(rng: np.random.Generator) -> dict[str, Any]:
    """A PCG64 generator's state as plain values (its 128-bit integers as strings)."""
    state = rng.bit_generator.state
    if state["bit_generator"] != "PCG64":
        raise ValueError("only PCG64 generators can be saved")
    inner = state["state"]
    return {
        "state": str(inner["state"]),
        "inc": str(inner["inc"]),
        "has_uint32": int(state["has_uint32"]),
        "uinteger": int(state["uinteger"]),
    }


def rng_from_tensors(rng: np.random.Generator, saved: dict[str, Any]) -> None:
    """Restore :func:`rng_to_tensors` into ``rng``."""
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": int(saved["state"]), "inc": int(saved["inc"])},
        "has_uint32": int(saved["has_uint32"]),
        "uinteger": int(saved["uinteger"]),
    }

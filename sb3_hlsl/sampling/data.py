"""TrajectoryBatch: the one currency between sampling and training.

Every sampler returns one, the filters select rows of it and the trainer reads batches of it.
Trajectories are padded to the level's horizon; positions at or after ``lengths`` hold zero
states, action 0 and probabilities 1e-9 (as in the reference) and are masked by the loss.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

#: probability written into padded positions (never used by the loss; kept for the diagnostics)
PAD_PROB = 1e-9


@dataclass
class TrajectoryBatch:
    """B padded trajectories (or, at level 1, B sets of (s, a) pairs).

    :param observations: (B, T, obs_dim) float32, FULL env observations (the model drops dims itself).
    :param actions: (B, T) int64 recorded (possibly relabelled) actions; on a box of actions
        (B, T, A) float32 normalised actions in [-1, 1] (:mod:`sb3_hlsl.model.actions`).
    :param probs: (B, T, n_actions) float32 action probabilities of the policy that acted; on a box
        of actions its mean actions (B, T, A).
    :param lengths: (B,) int64 valid steps; T for level-1 pair sets and for reset-mode runs.
    :param level: the level whose skill produced the rows (1 for primitive pair sets).
    :param source: (B,) int64 which set made each row (see the sampler's label names), for logging
        and for the ratio rule that treats argmax and repulsion rows differently.
    :param terminated: (B,) bool, the copy's episode ended inside the trajectory.
    :param final_states: (B, S) float64 env states at the end (for warm-up starts), or None.
    :param skills: (B, latent) float32 the top-level code of each row, or None.
    :param final_observations: (B, D) float32 observations at the end (after the last recorded
        step), or None; where the travel metrics read the final position on envs without state access.
    """

    observations: Tensor
    actions: Tensor
    probs: Tensor
    lengths: Tensor
    level: int
    source: Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.long))
    terminated: Tensor | None = None
    final_states: np.ndarray | None = None
    skills: Tensor | None = None
    final_observations: np.ndarray | None = None

    def __post_init__(self) -> None:
        b = self.observations.shape[0]
        if self.source.numel() == 0 and b > 0:
            self.source = torch.zeros(b, dtype=torch.long)
        for name in ("actions", "probs", "lengths", "source"):
            if getattr(self, name).shape[0] != b:
                raise ValueError(f"TrajectoryBatch.{name} has {getattr(self, name).shape[0]} rows, expected {b}")

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.observations.shape[1])

    @property
    def n_steps(self) -> int:
        """Valid env steps held (the sum of lengths)."""
        return int(self.lengths.sum())

    def valid_mask(self) -> Tensor:
        """(B, T) bool: True at positions before each row's length."""
        return torch.arange(self.horizon).unsqueeze(0) < self.lengths.unsqueeze(1)

    def select(self, index: Tensor | np.ndarray | Sequence[int]) -> TrajectoryBatch:
        """Rows ``index`` (any order, repeats allowed)."""
        idx = torch.as_tensor(np.asarray(index), dtype=torch.long)
        return replace(
            self,
            observations=self.observations[idx],
            actions=self.actions[idx],
            probs=self.probs[idx],
            lengths=self.lengths[idx],
            source=self.source[idx],
            terminated=None if self.terminated is None else self.terminated[idx],
            final_states=None if self.final_states is None else self.final_states[idx.numpy()],
            skills=None if self.skills is None else self.skills[idx],
            final_observations=None if self.final_observations is None else self.final_observations[idx.numpy()],
        )

    #: the tensors a saved batch keeps (``terminated`` / ``final_states`` only matter within an iteration)
    SAVED_TENSORS: ClassVar[tuple[str, ...]] = ("observations", "actions", "probs", "lengths", "source")

    def to_dict(self) -> dict[str, Any]:
        """Tensors and plain values only, so a trainer state loads with ``torch.load(weights_only=True)``.

        ``terminated`` and ``final_states`` are not kept: they are used within the iteration that
        sampled the batch, never by the pending data or the reused selection rollouts of a resume.
        """
        out: dict[str, Any] = {name: getattr(self, name) for name in self.SAVED_TENSORS}
        out["level"] = self.level
        out["skills"] = self.skills
        return out

    @classmethod
    def from_dict(cls, saved: dict[str, Any]) -> TrajectoryBatch:
        """The batch :meth:`to_dict` saved."""
        tensors = {name: saved[name] for name in cls.SAVED_TENSORS}
        return cls(**tensors, level=int(saved["level"]), skills=saved["skills"])

"""What the samplers of one iteration share: :class:`SamplingContext`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.envs.base import BatchEnvFactory
from sb3_hlsl.model.hierarchy import SkillHierarchy

__all__ = ["SamplingContext"]


@dataclass(frozen=True)
class SamplingContext:
    """The model, its frozen copy, the env copies and the random streams every sampler draws on.

    One object instead of the same six arguments in every sampler: the trainer builds it once per
    call, the samplers read what they need.

    :param hierarchy: the model being trained (its skills are sampled and labelled).
    :param env_factory: ``n -> BatchEnv`` of ``n`` copies, re-seeded from the run's generator.
    :param rng: the run's NumPy generator (skill draws, set splits, bootstrap positions).
    :param generator: the run's torch generator (stochastic sub-skill choices).
    :param grid: the latent grid that warm-up and bootstrap rollouts draw their skills from.
    :param old: the frozen copy that runs warm-ups and bootstrap rollouts (None: none needed).
    :param code_pool_size: draw those grid skills from the first ``code_pool_size`` grid points
        (the reference's bug d); None: the full grid.
    :param state_access: whether the env batches can report and set their state; False (envpool):
        warm-ups run in place (:func:`~sb3_hlsl.sampling.rollout.warm_up_in_place`).
    """

    hierarchy: SkillHierarchy
    env_factory: BatchEnvFactory
    rng: np.random.Generator
    generator: torch.Generator
    grid: Tensor | None = None
    old: SkillHierarchy | None = None
    code_pool_size: int | None = None
    state_access: bool = True

    def grid_codes(self, n: int) -> Tensor:
        """``n`` codes drawn uniformly from the grid (or its first ``code_pool_size`` points): (n, latent)."""
        if self.grid is None:
            raise ValueError("this sampler draws skills from the latent grid: give the SamplingContext its grid")
        size = self.grid.shape[0]
        pool = size if self.code_pool_size is None else min(self.code_pool_size, size)
        return self.grid[torch.from_numpy(self.rng.integers(0, pool, size=n))]

    def replace(self, **changes: object) -> SamplingContext:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

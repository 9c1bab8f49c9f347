"""The composition guard: undo a primitive retraining step that breaks what level 2 composes (not in the paper)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.extensions.base import Extension, ExtensionError, register_extension
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.training.diagnostics import metrics_from_batch

if TYPE_CHECKING:
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer

#: reset seed of the guard's env copies and generator: every model is measured on the same starts
GUARD_SEED = 12345


@register_extension
@dataclass
class CompositionGuard(Extension):
    """In the primitive retrainings, undo an iteration whose new primitives break level 2.

    A primitive retraining (a level-1 phase bootstrapped on a higher level) can break what level 2
    composes while every 7-step primitive still succeeds (docs/benchmarks.md). The guard measures
    level 2's success (its grid, argmax, from fixed reset states) at the phase start and after
    every iteration; an iteration that leaves it below ``share`` of the phase-start value is undone,
    and the next iteration trains on the same data again. It measures with its own env copies and
    generator, so a run in which it never undoes anything trains exactly as without it.

    :param share: the least share of the phase-start level-2 success an iteration must keep, in (0, 1].
    """

    name = "composition_guard"

    share: float = 0.5
    _reference: float | None = field(default=None, init=False, repr=False, compare=False)
    _env: BatchEnv | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.share, bool) or not isinstance(self.share, int | float) or not 0.0 < self.share <= 1.0:
            raise ExtensionError(f"CompositionGuard.share must be in (0, 1], got {self.share!r}")
        self.share = float(self.share)

    def bind(self, trainer: HLSLTrainer) -> None:
        if trainer.hierarchy.n_levels < 2:
            raise ExtensionError("CompositionGuard watches level 2: it needs a hierarchy of at least 2 levels")

    def on_env_change(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = None

    def guards(self, trainer: HLSLTrainer, phase: Phase) -> bool:
        return phase.level == 1 and phase.bootstrap is not None

    def on_phase_start(self, trainer: HLSLTrainer, phase: Phase) -> None:
        self._reference = self.level2_success(trainer) if self.guards(trainer, phase) else None

    def accept(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> bool:
        if self._reference is None:  # resumed from a checkpoint that kept no reference
            self._reference = self.level2_success(trainer)
        success = self.level2_success(trainer)
        keep = success >= self.share * self._reference
        record.log(self.name, "level_2_success", success)
        record.log(self.name, "undone", float(not keep))
        if not keep:
            warnings.warn(
                f"phase {trainer.phase_index} (level 1), iteration {trainer.iteration}: the retrained primitives "
                f"dropped level 2's success from {self._reference:.0%} to {success:.0%}; the iteration was "
                "undone (CompositionGuard)",
                stacklevel=2,
            )
        return keep

    def level2_success(self, trainer: HLSLTrainer) -> float:
        """Level-2 success of the current model: its grid's argmax rollouts from the guard's fixed starts."""
        grid = trainer.grid
        if self._env is None:
            self._env = make_batch_env(trainer.env_template_or_raise(), len(grid), time_limit=False)
        self._env.seed(GUARD_SEED)
        generator = torch.Generator().manual_seed(GUARD_SEED)
        batch, _ = rollout(trainer.hierarchy, 2, grid, self._env, generator=generator)
        trainer.count_env_steps(batch.n_steps)
        return metrics_from_batch(batch, 2, trainer.hierarchy.horizon(2), None).success_rate

    def state_dict(self) -> dict[str, Any]:
        return {"reference": self._reference}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        reference = state.get("reference")
        self._reference = None if reference is None else float(reference)

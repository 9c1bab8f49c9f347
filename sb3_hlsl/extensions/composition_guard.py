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
#: measure="expressivity": a level whose phase-start hold share is below this has nothing to keep
#: (a falling level scores 1e-4 .. 1e-2, and its noise must not undo iterations)
MIN_GUARDED_HOLD = 0.1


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

    ``measure="expressivity"`` guards what the levels above can do instead of whether they stay up:
    the skill planner's hold share (:func:`~sb3_hlsl.planning.skill_expressivity`, one episode from
    the guard's reset seed) of every level >= 2 trained so far, each of which must keep ``share``
    of its phase-start value; a level that held less than 10% of the primitive planner at the
    phase start (:data:`MIN_GUARDED_HOLD`, a level that already falls) is not guarded. A primitive
    retraining can take level 2's hold from 97% to 0% while its grid still survives from reset
    (issue 23, ``experiments/phase_expressivity.py``), which the success measure does not see. The
    planner knows CartPole-mod's tasks only.

    :param share: the least share of the phase-start measure an iteration must keep, in (0, 1].
    :param measure: ``"success"``: level 2's grid success from reset; ``"expressivity"``: the hold
        expressivity of every level >= 2 trained so far, level by level.
    """

    name = "composition_guard"

    share: float = 0.5
    measure: str = "success"
    #: the phase-start measure: level 2's success, or per level its hold expressivity
    _reference: float | dict[int, float] | None = field(default=None, init=False, repr=False, compare=False)
    _primitive: dict[str, float] | None = field(default=None, init=False, repr=False, compare=False)
    _env: BatchEnv | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.share, bool) or not isinstance(self.share, int | float) or not 0.0 < self.share <= 1.0:
            raise ExtensionError(f"CompositionGuard.share must be in (0, 1], got {self.share!r}")
        self.share = float(self.share)
        if self.measure not in ("success", "expressivity"):
            raise ExtensionError(
                f"CompositionGuard.measure must be 'success' or 'expressivity', got {self.measure!r}"
            )

    def bind(self, trainer: HLSLTrainer) -> None:
        if trainer.hierarchy.n_levels < 2:
            raise ExtensionError("CompositionGuard watches level 2: it needs a hierarchy of at least 2 levels")
        if self.measure == "expressivity" and trainer.env_template is not None:
            from sb3_hlsl.planning.expressivity import require_planner_env

            require_planner_env(trainer.env_template, "CompositionGuard(measure='expressivity')", ExtensionError)

    def on_env_change(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = None
        self._primitive = None

    def guards(self, trainer: HLSLTrainer, phase: Phase) -> bool:
        return phase.level == 1 and phase.bootstrap is not None

    def on_phase_start(self, trainer: HLSLTrainer, phase: Phase) -> None:
        self._reference = self.measure_now(trainer) if self.guards(trainer, phase) else None

    def measure_now(self, trainer: HLSLTrainer) -> float | dict[int, float]:
        """The guarded measure of the current model (``measure`` says which)."""
        return self.level2_success(trainer) if self.measure == "success" else self.hold_expressivity(trainer)

    def accept(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> bool:
        if self._reference is None:  # resumed from a checkpoint that kept no reference
            self._reference = self.measure_now(trainer)
        now, reference = self.measure_now(trainer), self._reference
        if isinstance(now, float):
            assert isinstance(reference, float)
            keep = now >= self.share * reference
            record.log(self.name, "level_2_success", now)
            what = f"level 2's success from {reference:.0%} to {now:.0%}"
        else:
            assert isinstance(reference, dict)
            broken = [lv for lv, x in now.items()
                      if reference.get(lv, 0.0) >= MIN_GUARDED_HOLD and x < self.share * reference[lv]]
            keep = not broken
            for level, x in now.items():
                record.log(self.name, f"level_{level}_hold", x)
            what = ", ".join(f"level {lv}'s hold from {reference[lv]:.0%} to {now[lv]:.0%}" for lv in broken)
        record.log(self.name, "undone", float(not keep))
        if not keep:
            warnings.warn(
                f"phase {trainer.phase_index} (level 1), iteration {trainer.iteration}: the retrained primitives "
                f"dropped {what}; the iteration was undone (CompositionGuard)",
                stacklevel=2,
            )
        return keep

    def hold_expressivity(self, trainer: HLSLTrainer) -> dict[int, float]:
        """Per level >= 2 trained so far: the planner's hold share (capped at 1), one episode from the guard's seed."""
        from sb3_hlsl.planning import skill_expressivity
        from sb3_hlsl.training.schedule import top_level_trained

        top = top_level_trained(trainer.schedule, trainer.phase_index)
        measured = skill_expressivity(trainer.hierarchy, levels=range(2, top + 1), tasks=["hold"], n_episodes=1,
                                      seed=GUARD_SEED, primitive_returns=self._primitive)
        if self._primitive is None:
            self._primitive = {"hold": measured["tasks"]["hold"]["primitive_return"]}
        return {int(lv): min(shares["hold"] or 0.0, 1.0) for lv, shares in measured["levels"].items()}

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
        if isinstance(self._reference, dict):
            return {"reference": None, "reference_levels": {str(k): v for k, v in self._reference.items()}}
        return {"reference": self._reference}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        reference, levels = state.get("reference"), state.get("reference_levels")
        if levels is not None:
            self._reference = {int(k): float(v) for k, v in dict(levels).items()}
        else:
            self._reference = None if reference is None else float(reference)

"""The composition guard: undo a retraining step that breaks what the levels above compose (not in the paper)."""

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
#: what the guard can watch (``measure``)
MEASURES = ("success", "expressivity", "both")
#: which bootstrapped phases it guards (``phases``)
PHASES = ("primitive", "bootstrapped")
#: which levels above the phase's the success measure watches (``success_levels``)
SUCCESS_LEVELS = ("next", "all")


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
    planner knows CartPole-mod's tasks only. ``measure="both"`` undoes an iteration that breaks
    either: the two measures fail on different seeds (docs/upper-levels.md).

    ``phases="bootstrapped"`` also guards the level-2 phases bootstrapped on level 3, against
    level 3 (its grid success, its hold): retraining level 2 changes what level 3's codes compose
    as retraining level 1 changes level 2's (seed 0's level 3 held 89% after phase 10 and 0% after
    the level-2 phase 11 with ``measure="both"``).

    ``success_levels="all"`` has the success measure watch every level above the phase's trained so
    far, each against its own phase-start value, not only the next one: in a primitive retraining
    level 3's survival from reset can fall from 99% to 9% while level 2's grid still succeeds and
    level 3's planner hold stays at 90% (the planner picks the codes that stay up; seed 4 of the
    two-measure guard, phase 10, docs/upper-levels.md).

    :param share: the least share of the phase-start measure an iteration must keep, in (0, 1].
    :param measure: ``"success"``: level 2's grid success from reset; ``"expressivity"``: the hold
        expressivity of every level >= 2 trained so far, level by level; ``"both"``: each of these.
    :param phases: ``"primitive"``: the primitive retrainings (bootstrapped level-1 phases) guard
        the levels above level 1; ``"bootstrapped"``: every bootstrapped phase guards the levels
        above its own (in a level-2 phase, ``"success"`` is level 3's grid success).
    :param success_levels: ``"next"``: the success measure watches the level just above the phase's;
        ``"all"``: every level above it trained so far.
    """

    name = "composition_guard"

    share: float = 0.5
    measure: str = "success"
    phases: str = "primitive"
    success_levels: str = "next"
    #: the phase-start measures by name (``level_2_success``, ``level_L_hold``)
    _reference: dict[str, float] | None = field(default=None, init=False, repr=False, compare=False)
    _primitive: dict[str, float] | None = field(default=None, init=False, repr=False, compare=False)
    _env: BatchEnv | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.share, bool) or not isinstance(self.share, int | float) or not 0.0 < self.share <= 1.0:
            raise ExtensionError(f"CompositionGuard.share must be in (0, 1], got {self.share!r}")
        self.share = float(self.share)
        if self.measure not in MEASURES:
            raise ExtensionError(
                f"CompositionGuard.measure must be one of {', '.join(map(repr, MEASURES))}, got {self.measure!r}"
            )
        if self.phases not in PHASES:
            raise ExtensionError(
                f"CompositionGuard.phases must be one of {', '.join(map(repr, PHASES))}, got {self.phases!r}"
            )
        if self.success_levels not in SUCCESS_LEVELS:
            raise ExtensionError(
                f"CompositionGuard.success_levels must be one of {', '.join(map(repr, SUCCESS_LEVELS))}, "
                f"got {self.success_levels!r}"
            )

    @property
    def watches_success(self) -> bool:
        return self.measure in ("success", "both")

    @property
    def watches_expressivity(self) -> bool:
        return self.measure in ("expressivity", "both")

    def bind(self, trainer: HLSLTrainer) -> None:
        if trainer.hierarchy.n_levels < 2:
            raise ExtensionError("CompositionGuard watches level 2: it needs a hierarchy of at least 2 levels")
        if self.watches_expressivity and trainer.env_template is not None:
            from sb3_hlsl.planning.expressivity import require_planner_env

            require_planner_env(trainer.env_template, f"CompositionGuard(measure={self.measure!r})", ExtensionError)

    def on_env_change(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = None
        self._primitive = None

    def guards(self, trainer: HLSLTrainer, phase: Phase) -> bool:
        if phase.bootstrap is None:
            return False
        return phase.level == 1 or (self.phases == "bootstrapped" and phase.level < trainer.hierarchy.n_levels)

    def on_phase_start(self, trainer: HLSLTrainer, phase: Phase) -> None:
        self._reference = self.measure_now(trainer, phase) if self.guards(trainer, phase) else None

    def measure_now(self, trainer: HLSLTrainer, phase: Phase) -> dict[str, float]:
        """The guarded measures of the current model by name (``measure`` says which), above ``phase``'s level."""
        from sb3_hlsl.training.schedule import top_level_trained

        measures: dict[str, float] = {}
        above = phase.level + 1
        if self.watches_success:
            highest = top_level_trained(trainer.schedule, trainer.phase_index) if self.success_levels == "all" else 0
            for level in range(above, max(highest, above) + 1):
                measures[f"level_{level}_success"] = self.level_success(trainer, level)
        if self.watches_expressivity:
            held = self.hold_expressivity(trainer, lowest=above)
            measures.update({f"level_{lv}_hold": x for lv, x in held.items()})
        return measures

    def accept(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> bool:
        if self._reference is None:  # resumed from a checkpoint that kept no reference
            self._reference = self.measure_now(trainer, phase)
        now, reference = self.measure_now(trainer, phase), self._reference
        broken = [key for key, x in now.items() if self.guarded(key, reference) and x < self.share * reference[key]]
        for key, x in now.items():
            record.log(self.name, key, x)
        record.log(self.name, "undone", float(bool(broken)))
        if broken:
            what = ", ".join(f"{describe(key)} from {reference[key]:.0%} to {now[key]:.0%}" for key in broken)
            warnings.warn(
                f"phase {trainer.phase_index} (level {phase.level}), iteration {trainer.iteration}: the retrained "
                f"{'primitives' if phase.level == 1 else f'level {phase.level}'} dropped {what}; the iteration "
                "was undone (CompositionGuard)",
                stacklevel=2,
            )
        return not broken

    @staticmethod
    def guarded(key: str, reference: Mapping[str, float]) -> bool:
        """Whether a measure had something to keep at the phase start (a hold share under the floor has not)."""
        if key not in reference:
            return False
        return not key.endswith("_hold") or reference[key] >= MIN_GUARDED_HOLD

    def hold_expressivity(self, trainer: HLSLTrainer, lowest: int = 2) -> dict[int, float]:
        """Per level >= ``lowest`` trained so far: the planner's hold share (capped at 1), one episode."""
        from sb3_hlsl.planning import skill_expressivity
        from sb3_hlsl.training.schedule import top_level_trained

        top = top_level_trained(trainer.schedule, trainer.phase_index)
        measured = skill_expressivity(trainer.hierarchy, levels=range(lowest, top + 1), tasks=["hold"], n_episodes=1,
                                      seed=GUARD_SEED, primitive_returns=self._primitive)
        if self._primitive is None:
            self._primitive = {"hold": measured["tasks"]["hold"]["primitive_return"]}
        return {int(lv): min(shares["hold"] or 0.0, 1.0) for lv, shares in measured["levels"].items()}

    def level_success(self, trainer: HLSLTrainer, level: int = 2) -> float:
        """A level's success in the current model: its grid's argmax rollouts from the guard's fixed starts."""
        grid = trainer.grid
        if self._env is None:
            self._env = make_batch_env(trainer.env_template_or_raise(), len(grid), time_limit=False)
        self._env.seed(GUARD_SEED)
        generator = torch.Generator().manual_seed(GUARD_SEED)
        batch, _ = rollout(trainer.hierarchy, level, grid, self._env, generator=generator)
        trainer.count_env_steps(batch.n_steps)
        return metrics_from_batch(batch, level, trainer.hierarchy.horizon(level), None).success_rate

    def state_dict(self) -> dict[str, Any]:
        return {"reference": None if self._reference is None else dict(self._reference)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Also reads the older formats: a float (level 2's success) and ``reference_levels`` (hold shares)."""
        reference, levels = state.get("reference"), state.get("reference_levels")
        if levels is not None:
            self._reference = {f"level_{int(k)}_hold": float(v) for k, v in dict(levels).items()}
        elif isinstance(reference, Mapping):
            self._reference = {str(k): float(v) for k, v in reference.items()}
        else:
            self._reference = None if reference is None else {"level_2_success": float(reference)}


def describe(key: str) -> str:
    """``level_2_hold`` -> "level 2's hold" (the guard's warning)."""
    _, level, what = key.split("_", 2)
    return f"level {level}'s {what}"

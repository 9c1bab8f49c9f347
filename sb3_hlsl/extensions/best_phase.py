"""Best phase: end training with the phase whose upper levels the planner scores best (not in the paper)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from sb3_hlsl.extensions.base import Extension, ExtensionError, is_int_at_least, register_extension

if TYPE_CHECKING:
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer


def selection_score(shares: Mapping[str, Mapping[str, float | None]], survival: float | None = None) -> float:
    """``{level: {task: share}}`` -> the mean over levels >= 2 and tasks of min(share, 1) (None counts 0).

    The cap keeps one task from buying another; ``experiments/select_phase.py`` scores saved phases with it.
    With ``survival`` (the top level's share of probe rollouts that survive from reset, in [0, 1]) the
    mean is multiplied by it: a phase whose skills fall pays for it whatever the planner gets out of them.
    """
    values = [min(v or 0.0, 1.0) for level, tasks in shares.items() if int(level) >= 2 for v in tasks.values()]
    score = sum(values) / len(values) if values else 0.0
    return score if survival is None else score * survival


@register_extension
@dataclass
class BestPhase(Extension):
    """Measure the upper levels' skill expressivity after every phase; end with the best phase's weights.

    The upper levels' expressivity swings from phase to phase: a primitive retraining can take
    level 2's hold from 97% to 0% and the next one bring it back, and the last phase is one draw of
    that chain (issue 23, ``experiments/phase_expressivity.py``). This keeps, from ``from_phase`` on,
    a copy of the whole hierarchy at the end of the phase that scores best, and ends the run with
    it. The score is the mean over levels >= 2 and ``tasks`` of the planner's expressivity share
    (:func:`~sb3_hlsl.planning.skill_expressivity`), each capped at 1, on ``episodes`` reset seeds
    from ``seed``, which the report's yardstick (seeds 0-2) does not use, so the choice is not
    made on the starts it is judged on. Ties go to the later phase. The measurement touches none
    of the trainer's random streams: every phase trains exactly as without the extension.

    With ``survival=True`` the score is multiplied by the top level's survival from reset: the share
    of the repertoire probe's grid (:func:`~sb3_hlsl.sampling.selection.latent_grid`, 4 x 4, the 1st
    to the 99th percentile) that does not fall within its horizon, each code from ``survival_starts``
    reset states seeded from ``seed`` (the report's probe uses seed 0). The planner scores what the
    skills can do; survival adds whether they stay up, which the planner does not see (it picks the
    codes that do): on seeds 0-4 the best phase by expressivity alone left level 3's survival >= 95%
    on 2 seeds, this on 4 (docs/upper-levels.md).

    The planner knows CartPole-mod's tasks only: other envs get a clear error, unless ``tasks=[]``
    with ``survival=True``. Then the score is survival alone, on any env: the mean over the levels
    >= 2 trained so far of each level's survival from reset, measured as above. On Hopper-v5 a
    level's survival swings across phases as on CartPole-mod (seed 0's level 3: 92% of its
    training grid standing after phase 12, 0% at the end; docs/envs.md), and survival is what
    there is to judge without a planner. The mean, not the top level alone, so that a run whose
    top level never stands still ends with a level 2 that does.

    Logs at the end of every phase it scores: ``score``, ``best_score`` and ``best_phase``, and with
    ``survival`` the phase's ``survival`` (the top level's); with ``tasks=[]`` also
    ``survival_level_<L>`` for every level it measured.

    :param from_phase: the first schedule phase whose end is a candidate; None: the first phase
        that trains the top level (before it the hierarchy has no top level to judge).
    :param episodes: planner episodes per task (>= 1).
    :param seed: the first reset seed of the planner's episodes.
    :param tasks: expressivity tasks (names of :data:`~sb3_hlsl.planning.EXPRESSIVITY_TASKS`);
        ``[]`` with ``survival=True``: score survival alone (any env).
    :param survival: multiply the score by the top level's survival from reset.
    :param survival_starts: reset states per probe code of the survival measurement (>= 1).
    """

    name = "best_phase"

    from_phase: int | None = None
    episodes: int = 1
    seed: int = 1000
    tasks: list[str] = field(default_factory=lambda: ["hold", "goto+10", "goto-10"])
    survival: bool = False
    survival_starts: int = 20
    _best: tuple[float, int, dict[str, torch.Tensor]] | None = field(
        default=None, init=False, repr=False, compare=False
    )
    _primitive: dict[str, float] | None = field(default=None, init=False, repr=False, compare=False)
    _survival: float = field(default=0.0, init=False, repr=False, compare=False)
    _level_survival: dict[int, float] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from sb3_hlsl.planning.expressivity import EXPRESSIVITY_TASKS

        f = self.from_phase
        if f is not None and not is_int_at_least(f, 0):
            raise ExtensionError(f"BestPhase.from_phase must be None or a phase index >= 0, got {f!r}")
        e = self.episodes
        if not is_int_at_least(e, 1):
            raise ExtensionError(f"BestPhase.episodes must be an integer >= 1, got {e!r}")
        if not is_int_at_least(self.seed, 0):
            raise ExtensionError(f"BestPhase.seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.tasks, list | tuple) or any(t not in EXPRESSIVITY_TASKS for t in self.tasks):
            raise ExtensionError(
                f"BestPhase.tasks must be a list of {sorted(EXPRESSIVITY_TASKS)}, got {self.tasks!r}"
            )
        self.tasks = list(self.tasks)
        if not isinstance(self.survival, bool):
            raise ExtensionError(f"BestPhase.survival must be true or false, got {self.survival!r}")
        if not self.tasks and not self.survival:
            raise ExtensionError(
                "BestPhase with tasks=[] has nothing to score: give planner tasks, or survival=true to score "
                "the levels' survival alone"
            )
        if not is_int_at_least(self.survival_starts, 1):
            raise ExtensionError(f"BestPhase.survival_starts must be an integer >= 1, got {self.survival_starts!r}")

    def bind(self, trainer: HLSLTrainer) -> None:
        if trainer.hierarchy.n_levels < 2:
            raise ExtensionError("BestPhase scores the levels >= 2: it needs a hierarchy of at least 2 levels")
        if self.from_phase is not None and self.from_phase >= len(trainer.schedule):
            raise ExtensionError(
                f"BestPhase.from_phase={self.from_phase} is past the schedule's last phase "
                f"({len(trainer.schedule) - 1}); choose a phase index in 0..{len(trainer.schedule) - 1}"
            )
        if trainer.env_template is not None and self.tasks:
            from sb3_hlsl.planning.expressivity import require_planner_env

            require_planner_env(trainer.env_template, "BestPhase", ExtensionError)

    def on_env_change(self) -> None:
        self._primitive = None

    def first_candidate(self, trainer: HLSLTrainer) -> int:
        if self.from_phase is not None:
            return self.from_phase
        top = trainer.hierarchy.n_levels
        return next(i for i, p in enumerate(trainer.schedule) if p.level == top)

    @property
    def survival_only(self) -> bool:
        """No planner tasks: the score is the mean survival of the levels >= 2 (any env)."""
        return not self.tasks

    def score(self, trainer: HLSLTrainer) -> float:
        """Mean over levels >= 2 (those trained so far) and tasks of min(expressivity share, 1).

        With no tasks: the mean over those levels of their survival from reset.
        """
        from sb3_hlsl.planning import skill_expressivity
        from sb3_hlsl.training.schedule import top_level_trained

        trained = top_level_trained(trainer.schedule, trainer.phase_index)
        if self.survival_only:
            self._level_survival = {level: self.level_survival(trainer, level) for level in range(2, trained + 1)}
            self._survival = self._level_survival[trained]
            return sum(self._level_survival.values()) / len(self._level_survival)
        measured = skill_expressivity(
            trainer.hierarchy, levels=range(2, trained + 1), tasks=self.tasks, n_episodes=self.episodes,
            seed=self.seed, primitive_returns=self._primitive,
        )
        if self._primitive is None:
            self._primitive = {t: measured["tasks"][t]["primitive_return"] for t in self.tasks}
        return selection_score(measured["levels"], self.top_survival(trainer, trained) if self.survival else None)

    def top_survival(self, trainer: HLSLTrainer, level: int) -> float:
        """The share of the probe grid's rollouts of ``level`` from reset that survive its horizon (argmax)."""
        self._survival = self.level_survival(trainer, level)
        return self._survival

    def level_survival(self, trainer: HLSLTrainer, level: int) -> float:
        """:meth:`top_survival` of any level, recording nothing."""
        from sb3_hlsl.evaluation.repertoire import probe_survival

        survived, steps = probe_survival(trainer.hierarchy, level, trainer.env_template_or_raise(),
                                         n_starts=self.survival_starts, seed=self.seed)
        trainer.count_env_steps(steps)
        return float(survived.mean())

    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        last_iteration = trainer.iteration == phase.iterations - 1
        if not last_iteration or trainer.phase_index < self.first_candidate(trainer):
            return
        score = self.score(trainer)
        if self._best is None or score >= self._best[0]:
            weights = {k: v.detach().clone() for k, v in trainer.hierarchy.state_dict().items()}
            self._best = (score, trainer.phase_index, weights)
        record.log(self.name, "score", score)
        if self.survival:
            record.log(self.name, "survival", self._survival)
        if self.survival_only:
            for level, alive in self._level_survival.items():
                record.log(self.name, f"survival_level_{level}", alive)
        record.log(self.name, "best_score", self._best[0])
        record.log(self.name, "best_phase", self._best[1])
        if trainer.phase_index == len(trainer.schedule) - 1 and self._best[1] != trainer.phase_index:
            trainer.hierarchy.load_state_dict(self._best[2])  # the run ends with the best phase's weights

    def state_dict(self) -> dict[str, Any]:
        if self._best is None:
            return {"best": None}
        score, phase, weights = self._best
        return {"best": {"score": score, "phase": phase, "weights": weights}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        best = state.get("best")
        self._best = None if best is None else (float(best["score"]), int(best["phase"]), dict(best["weights"]))

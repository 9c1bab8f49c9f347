"""Level restarts: run a level's first phase again, from fresh weights, when it ends dead (not in the paper)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from sb3_hlsl.extensions.base import Extension, ExtensionError, is_int_at_least, register_extension

if TYPE_CHECKING:
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer


@register_extension
@dataclass
class LevelRestart(Extension):
    """Re-initialise a level >= 2 whose first phase leaves it dead, and run that phase again.

    A level's first phase decides whether it ever works: on CartPole-mod seed 0 the level-3 phase
    ended with 0% of its grid skills surviving their horizon from reset, level 3 never recovered,
    and the retrainings bootstrapped on its falling rollouts dragged level 2 from 72% to 7%
    (issue 23). The paper's answer is "a few runs may be required"; a restart of the one level is a
    new draw of it for the price of one phase, not of a whole run.

    At the end of a level's first phase (the first phase of the schedule that trains it), the
    trainer's own diagnostics give the share of the level's grid skills that last their horizon
    from reset. Below ``min_success`` the level gets fresh weights (drawn from the run's generator)
    and the phase runs again, at most ``max_restarts`` times; if every attempt ends below, the
    best attempt's weights are kept. Later phases are never restarted: the lower levels have been
    retrained on the level by then. A run in which no level ends below ``min_success`` trains
    exactly as without the extension.

    Logs at the end of each first phase it watches: ``success`` (of the attempt just ended),
    ``restarts`` (of this level so far) and ``restarted`` (1 where the phase runs again).

    :param min_success: the least grid success from reset, in [0, 1], a level's first phase must end with.
    :param max_restarts: the most restarts per level (>= 1).
    :param levels: the levels watched (each >= 2); None: every level >= 2.
    """

    name = "level_restart"

    min_success: float = 0.5
    max_restarts: int = 2
    levels: list[int] | None = None
    #: per level: restarts so far, and the best attempt (success, the level's weights) of its first phase
    _restarts: dict[int, int] = field(default_factory=dict, init=False, repr=False, compare=False)
    _best: dict[int, tuple[float, dict[str, torch.Tensor]]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        m = self.min_success
        if isinstance(m, bool) or not isinstance(m, int | float) or not 0.0 <= m <= 1.0:
            raise ExtensionError(f"LevelRestart.min_success must be in [0, 1] (a share of grid skills), got {m!r}")
        self.min_success = float(m)
        r = self.max_restarts
        if not is_int_at_least(r, 1):
            raise ExtensionError(f"LevelRestart.max_restarts must be an integer >= 1, got {r!r}")
        if self.levels is not None:
            if not isinstance(self.levels, list | tuple) or not self.levels or any(
                not is_int_at_least(x, 2) for x in self.levels
            ):
                raise ExtensionError(f"LevelRestart.levels must be None or a list of levels >= 2, got {self.levels!r}")
            self.levels = sorted({int(x) for x in self.levels})

    def bind(self, trainer: HLSLTrainer) -> None:
        n = trainer.hierarchy.n_levels
        if n < 2:
            raise ExtensionError("LevelRestart restarts levels >= 2: it needs a hierarchy of at least 2 levels")
        if self.levels is not None and max(self.levels) > n:
            raise ExtensionError(
                f"LevelRestart.levels={self.levels} names a level above the hierarchy's {n}; "
                f"choose levels in 2..{n}"
            )

    def watches(self, trainer: HLSLTrainer, phase_index: int) -> bool:
        """Whether phase ``phase_index`` is the first phase of the schedule to train a watched level."""
        level = trainer.schedule[phase_index].level
        if level < 2 or (self.levels is not None and level not in self.levels):
            return False
        return all(p.level != level for p in trainer.schedule[:phase_index])

    def restart_phase(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> bool:
        if not self.watches(trainer, trainer.phase_index):
            return False
        level, success = phase.level, float(record.metrics.success_rate)
        restarts = self._restarts.get(level, 0)
        record.log(self.name, "success", success)
        if success >= self.min_success:
            self._best.pop(level, None)
            record.log(self.name, "restarts", restarts)
            record.log(self.name, "restarted", 0.0)
            return False
        module = trainer.hierarchy.level_module(level)
        best = self._best.get(level)
        if best is None or success > best[0]:
            self._best[level] = (success, {k: v.detach().clone() for k, v in module.state_dict().items()})
        if restarts >= self.max_restarts:
            best_success, weights = self._best.pop(level)
            module.load_state_dict(weights)
            record.log(self.name, "restarts", restarts)
            record.log(self.name, "restarted", 0.0)
            warnings.warn(
                f"level {level} ended its first phase below {self.min_success:.0%} of its grid skills surviving "
                f"after {restarts} restarts; the best attempt ({best_success:.0%}) is kept (LevelRestart)",
                stacklevel=2,
            )
            return False
        self._restarts[level] = restarts + 1
        trainer.hierarchy.reinitialize_level(level, int(trainer.rng.integers(2**31)))
        record.log(self.name, "restarts", restarts + 1)
        record.log(self.name, "restarted", 1.0)
        warnings.warn(
            f"level {level} ended its first phase (schedule phase {trainer.phase_index}) with {success:.0%} of its "
            f"grid skills surviving from reset, below {self.min_success:.0%}: re-initialised, the phase runs again "
            f"(restart {restarts + 1} of at most {self.max_restarts}; LevelRestart)",
            stacklevel=2,
        )
        return True

    def state_dict(self) -> dict[str, Any]:
        return {
            "restarts": {str(k): v for k, v in self._restarts.items()},
            "best": {str(k): {"success": s, "weights": w} for k, (s, w) in self._best.items()},
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self._restarts = {int(k): int(v) for k, v in dict(state.get("restarts") or {}).items()}
        self._best = {
            int(k): (float(v["success"]), dict(v["weights"])) for k, v in dict(state.get("best") or {}).items()
        }

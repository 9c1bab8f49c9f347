"""Warm starts: unbootstrapped level phases also learn from states their own skills hand over (not in the paper)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from sb3_hlsl.extensions.base import Extension, ExtensionError, register_extension
from sb3_hlsl.sampling.level_sets import StartVariant

if TYPE_CHECKING:
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer


@register_extension
@dataclass
class WarmStart(Extension):
    """In the level >= 2 phases that are not bootstrapped, start a share of the rollouts warm.

    Those phases (every phase of the top level, and level 2 before level 3 exists) otherwise only
    ever start from reset, never from a state another skill handed over, which is what chaining
    skills through ``SkillWrapper`` asks of them. With this extension a random ``share`` of every
    set's rollouts starts where a random grid skill of the same level, as the model is now, ended
    its full horizon; the rest start from reset. The data size is unchanged (docs/deviations.md).
    Logs ``share``: the share in force in the iteration (0 in the phases it leaves alone).

    :param share: the share of rollouts that start warm, in (0, 1].
    """

    name = "warm_start"

    share: float = 0.5

    def __post_init__(self) -> None:
        if isinstance(self.share, bool) or not isinstance(self.share, int | float) or not 0.0 < self.share <= 1.0:
            raise ExtensionError(f"WarmStart.share must be in (0, 1], got {self.share!r}")
        self.share = float(self.share)

    def start_variant(self, trainer: HLSLTrainer, level: int) -> StartVariant | None:
        return StartVariant(level, None, share=self.share)

    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        record.log(self.name, "share", self.share if phase.level >= 2 and phase.bootstrap is None else 0.0)

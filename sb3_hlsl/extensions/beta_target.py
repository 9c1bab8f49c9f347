"""A KL weight below 1 at levels >= 2 (not in the paper)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from sb3_hlsl.extensions.base import Extension, ExtensionError, register_extension
from sb3_hlsl.training.loss import LossShaping

if TYPE_CHECKING:
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer


@register_extension
@dataclass
class BetaTarget(Extension):
    """The weight of the KL term at levels >= 2 once annealed.

    The logistic schedule rises to ``beta`` and the constant phases use it: below 1 the ELBO trades
    less information for prior fit, another guard against the collapse of one latent dimension.
    The reference's weight is 1, i.e. no extension (docs/deviations.md). Logs ``beta``, the
    weight in force at the level trained (the annealed value per step is ``train/level_L/beta``).

    :param beta: the KL weight, in (0, 1].
    """

    name = "beta_target"

    beta: float = 0.3

    def __post_init__(self) -> None:
        if isinstance(self.beta, bool) or not isinstance(self.beta, int | float) or not 0.0 < self.beta <= 1.0:
            raise ExtensionError(f"BetaTarget.beta must be in (0, 1], got {self.beta!r}")
        self.beta = float(self.beta)

    def loss_shaping(self, level: int, shaping: LossShaping) -> LossShaping:
        return shaping if level < 2 else replace(shaping, beta_target=self.beta)

    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        record.log(self.name, "beta", trainer.loss_shaping(phase.level).beta_target)

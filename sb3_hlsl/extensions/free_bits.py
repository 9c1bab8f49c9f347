"""Free bits: a per-dimension KL floor in the ELBO of levels >= 2 (not in the paper)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from sb3_hlsl.extensions.base import Extension, ExtensionError, check_level_range, register_extension
from sb3_hlsl.training.loss import LossShaping

if TYPE_CHECKING:
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer


@register_extension
@dataclass
class FreeBits(Extension):
    """Each latent dimension's KL term counts as ``max(KL_d, nats)``.

    Below the floor a dimension's KL has no gradient, so the loss stops pushing its posterior onto
    the prior: a guard against the collapse of one latent dimension. The skill selection's KL is
    never clamped. The reference's KL tolerance is 0, i.e. no extension (docs/deviations.md).

    Logs per iteration of a level it applies to: ``floor`` (the nats in force) and
    ``below_floor``, the share of (grid skill, dimension) posteriors whose KL is under the floor,
    i.e. where the loss no longer pulls toward the prior.

    :param nats: the floor, in nats per latent dimension (> 0).
    :param top_level: the highest level it applies to (levels ``bottom_level`` .. ``top_level``);
        None: every level from ``bottom_level`` up.
    :param bottom_level: the lowest level it applies to (>= 2). ``bottom_level=3`` floors the top
        level's KL alone, leaving level 2 as the paper trains it (issue 23: seed 0's level-3 encoder
        carried nothing, while free bits at level 2 cost level-3 survival).
    """

    name = "free_bits"

    nats: float = 1.0
    top_level: int | None = None
    bottom_level: int = 2

    def __post_init__(self) -> None:
        if isinstance(self.nats, bool) or not isinstance(self.nats, int | float) or not self.nats > 0:
            raise ExtensionError(f"FreeBits.nats must be > 0 (nats per latent dimension), got {self.nats!r}")
        self.nats = float(self.nats)
        check_level_range("FreeBits", self.bottom_level, self.top_level)

    def loss_shaping(self, level: int, shaping: LossShaping) -> LossShaping:
        if level < self.bottom_level or (self.top_level is not None and level > self.top_level):
            return shaping
        return replace(shaping, free_bits=self.nats)

    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        floor = trainer.loss_shaping(phase.level).free_bits
        if floor == 0.0:
            return
        mu, logvar = record.grid_mu.astype(np.float64), record.grid_logvar.astype(np.float64)  # (N, D)
        kl = -0.5 * (1.0 + logvar - mu**2 - np.exp(logvar))
        record.log(self.name, "floor", floor)
        record.log(self.name, "below_floor", float(np.mean(kl < floor)))

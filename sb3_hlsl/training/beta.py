"""KL weight (beta) schedule (docs/algorithm.md, section 3.4).

In "logistic" iterations the KL weight is annealed from ~0 to ~1 along a logistic curve over
one training call (one compression iteration), so the VAE first learns to reconstruct and only
then is pushed towards the prior; the schedule restarts at every compression iteration.  In
"const" iterations beta is the target (1.0) throughout.

The global step of a training call with ``E`` epochs of ``T = ceil(n / 8)`` batches is
``s = epoch * T + batch_index`` and the schedule length is ``E * T``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, overload

import numpy as np

__all__ = ["BetaMode", "BetaSchedule", "as_beta_mode", "logistic_beta", "n_batches"]

BetaMode = Literal["logistic", "const"]


def as_beta_mode(value: object) -> BetaMode:
    """``value`` as a :data:`BetaMode` (e.g. read back from a saved trainer state), or a clear error."""
    if value == "logistic":
        return "logistic"
    if value == "const":
        return "const"
    raise ValueError(f"beta mode must be 'logistic' or 'const', got {value!r}")


def n_batches(n_samples: int, batch_size: int) -> int:
    """Batches per epoch, ``ceil(n_samples / batch_size)`` (the last batch may be smaller)."""
    if batch_size <= 0:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    if n_samples < 0:
        raise ValueError(f"n_samples must be >= 0, got {n_samples}")
    return -(-n_samples // batch_size)


@overload
def logistic_beta(step: int, total_steps: int) -> float: ...
@overload
def logistic_beta(step: np.ndarray, total_steps: int) -> np.ndarray: ...


def logistic_beta(step: int | np.ndarray, total_steps: int) -> float | np.ndarray:
    """``1 / (1 + exp(-k (step - x0)))`` with ``x0 = total_steps / 2``, ``k = 12 / total_steps``.

    ``k`` is chosen so that the curve spans ``k * total_steps = 12`` "logits": ~0.0025 at step
    0, 0.5 half way and ~0.9975 at ``total_steps``, independent of the schedule length.

    :param step: global gradient step (scalar or array).
    :param total_steps: schedule length ``E * ceil(n / 8)`` (> 0).
    :returns: float for a scalar step, float64 array of the same shape for an array.
    """
    if total_steps <= 0:
        raise ValueError(f"total_steps must be positive, got {total_steps}")
    x0 = total_steps / 2.0
    k = 12.0 / total_steps
    s = np.asarray(step, dtype=np.float64)
    beta = 1.0 / (1.0 + np.exp(-k * (s - x0)))
    if np.ndim(step) == 0:
        return float(beta)
    return beta


@dataclass(frozen=True)
class BetaSchedule:
    """Beta as a function of the global step of one training call.

    :param mode: "logistic" (annealed, ``target * logistic_beta``) or "const" (``target``).
    :param total_steps: schedule length ``E * ceil(n / 8)``; required for "logistic".
    :param target: final / constant beta (1.0 in the reference).
    """

    mode: BetaMode = "logistic"
    total_steps: int | None = None
    target: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in ("logistic", "const"):
            raise ValueError(f"mode must be 'logistic' or 'const', got {self.mode!r}")
        if self.mode == "logistic" and (self.total_steps is None or self.total_steps <= 0):
            raise ValueError("logistic beta needs a positive total_steps")

    @classmethod
    def for_training(
        cls,
        n_samples: int,
        epochs: int,
        mode: BetaMode = "logistic",
        *,
        batch_size: int,
        target: float = 1.0,
    ) -> BetaSchedule:
        """Schedule of one training call over ``n_samples`` sequences for ``epochs`` epochs."""
        total = epochs * n_batches(n_samples, batch_size)
        if mode == "logistic":
            total = max(total, 1)
        return cls(mode=mode, total_steps=total, target=target)

    def __call__(self, step: int) -> float:
        if self.mode == "const":
            return float(self.target)
        assert self.total_steps is not None  # checked in __post_init__
        return float(self.target) * logistic_beta(int(step), self.total_steps)

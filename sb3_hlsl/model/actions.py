"""The primitive policy's action space: discrete (categorical policy) or a bounded box (Gaussian policy).

Inside the model a continuous action is *normalised*: ``u`` in ``[-1, 1]^A``, the box mapped
affinely, so the Gaussian's mean bound (``tanh``), its noise scale and the repulsion rule mean the
same on every env. :meth:`ActionSpec.to_env` turns ``u`` into the env's units at the env boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

__all__ = ["ActionSpec"]


@dataclass(frozen=True)
class ActionSpec:
    """What the primitive policy acts in.

    :param n: discrete: the number of actions; continuous: the box's dimensions A.
    :param low: continuous only: the box's lower bounds (A,); None for discrete actions.
    :param high: continuous only: the box's upper bounds (A,).
    """

    n: int
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"ActionSpec.n must be a positive integer, got {self.n!r}")
        if (self.low is None) != (self.high is None):
            raise ValueError("ActionSpec needs both low and high (a box) or neither (discrete actions)")
        if self.low is None:
            if self.n < 2:
                raise ValueError(f"a skill policy needs at least 2 discrete actions, got {self.n}")
            return
        assert self.high is not None
        low, high = tuple(float(v) for v in self.low), tuple(float(v) for v in self.high)
        if len(low) != self.n or len(high) != self.n:
            raise ValueError(f"a box of {self.n} dimensions needs {self.n} bounds each, got {len(low)} and {len(high)}")
        if not all(math.isfinite(v) for v in (*low, *high)):
            raise ValueError(
                f"the action box must have finite bounds, got low={low}, high={high}: declare the env's real "
                "bounds with gymnasium.wrappers.TransformAction(env, lambda a: a, Box(low, high))"
            )
        if not all(h > lo for lo, h in zip(low, high)):
            raise ValueError(f"the action box must have high > low in every dimension, got low={low}, high={high}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @classmethod
    def from_space(cls, space: spaces.Space) -> ActionSpec:
        """The spec of a ``Discrete`` or 1-D ``Box`` action space (any other is a ValueError)."""
        if isinstance(space, spaces.Discrete):
            return cls(int(space.n))
        if isinstance(space, spaces.Box) and len(space.shape) == 1:
            return cls(int(space.shape[0]), tuple(space.low.tolist()), tuple(space.high.tolist()))
        raise ValueError(f"the primitive policy acts in a Discrete or a 1-D Box action space, got {space}")

    @property
    def continuous(self) -> bool:
        return self.low is not None

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        """Actions as the env takes them: indices unchanged; normalised ``u`` (..., A) mapped onto the box."""
        if not self.continuous:
            return actions
        assert self.low is not None and self.high is not None
        low, high = np.asarray(self.low), np.asarray(self.high)
        u = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        return (low + (u + 1.0) * 0.5 * (high - low)).astype(np.float32)

    def from_env(self, actions: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`to_env` (continuous actions clipped to the box first)."""
        if not self.continuous:
            return actions
        assert self.low is not None and self.high is not None
        low, high = np.asarray(self.low), np.asarray(self.high)
        a = np.clip(np.asarray(actions, dtype=np.float64), low, high)
        return (2.0 * (a - low) / (high - low) - 1.0).astype(np.float32)

"""The batched-environment interface that every HLSL sampler drives.

HLSL samples on the order of 10^8 environment steps per training run. Stepping one Gymnasium env at
a time in Python would take hours, so the samplers talk to a *batch* of B copies of the env through
the small interface below: one call steps every copy. CartPole-mod, Pendulum-v1 and
MountainCarContinuous-v0 implement it in NumPy (:class:`~sb3_hlsl.envs.cartpole_mod.BatchCartPoleMod`,
:class:`~sb3_hlsl.envs.pendulum_batch.BatchPendulum`,
:class:`~sb3_hlsl.envs.mountain_car_batch.BatchMountainCarContinuous`); any Gymnasium env with a
``Discrete`` or finite 1-D ``Box`` action space and a 1-D ``Box`` observation space gets it through
:class:`~sb3_hlsl.envs.batch.GymBatchEnv`.

Conventions (shapes use B = ``num_envs``, D = observation size, S = state size):

- observations are ``float32`` arrays of shape ``(B, D)``; a copy's observation is what the single
  env would return;
- actions: for a ``Discrete(n)`` action space an integer array ``(B,)`` of indices ``0 .. n-1``; for
  a ``Box`` of shape ``(A,)`` (1-D, finite bounds) a float array ``(B, A)``, cast to the space's
  dtype (float32) before use. Box actions outside the bounds are allowed and clipped exactly as the
  Gymnasium env clips them (a NumPy twin reproduces the env's own clipping; ``GymBatchEnv`` hands
  the action to the env unchanged); NaN actions are refused;
- ``terminated`` is a bool array ``(B,)``; a copy that ended stays where it is until it is reset or
  its state is written (it is never stepped implicitly);
- ``mask`` arguments are bool arrays ``(B,)`` that select the copies a call acts on; ``None`` means
  all copies;
- states are ``float64`` arrays ``(B, S)`` that fully determine the future of a copy, so a rollout
  can start where another one ended. A batch that cannot report or set its state (envpool) says
  so with a ``supports_state = False`` attribute (absent means True) and raises
  ``NotImplementedError`` from ``get_state`` / ``set_state``; HLSL then runs warm-ups in place.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = ["BatchEnv", "BatchEnvFactory", "check_mask"]


def check_mask(mask: np.ndarray | None, num_envs: int) -> np.ndarray | None:
    """Validate a ``mask`` argument of the interface: None, or a bool array ``(num_envs,)``.

    Every ``BatchEnv`` refuses an int or wrongly sized mask the same way: an int array would index
    copies instead of selecting them, and NumPy would broadcast a short one silently.
    """
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise ValueError(f"mask must be a bool array of shape ({num_envs},), got dtype {m.dtype}")
    if m.shape != (num_envs,):
        raise ValueError(f"mask must have shape ({num_envs},) (one flag per copy), got {m.shape}")
    return m


@runtime_checkable
class BatchEnv(Protocol):
    """B copies of one environment, stepped together."""

    #: number of copies B
    num_envs: int
    #: the observation space of ONE copy (a ``Box`` of shape ``(D,)``)
    observation_space: spaces.Box
    @property
    def action_space(self) -> spaces.Discrete | spaces.Box:
        """The action space of ONE copy: a ``Discrete``, or a 1-D ``Box`` ``(A,)`` with finite bounds.

        (A read-only member, so an implementation may declare the narrower ``Discrete`` or ``Box``.)
        """

    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        """What HLSL knows about the env: which dimensions the networks see, position, angle."""

    def seed(self, seed: int | None) -> None:
        """Re-seed the generator used for resets."""

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset the copies in ``mask`` (all if None); return the observations of ALL copies ``(B, D)``."""

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Step the copies in ``mask`` with ``actions``; entries outside the mask are ignored.

        ``actions`` is an int array ``(B,)`` for a ``Discrete`` action space, a float array ``(B, A)``
        for a ``Box`` of shape ``(A,)`` (out-of-box values are clipped as the env clips them).
        Returns ``(observations (B, D), terminated (B,))``; copies outside the mask report ``False``.
        """

    def get_state(self) -> np.ndarray:
        """The full state of every copy, ``(B, S)`` float64."""

    def set_state(self, states: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Write ``states`` (``(B, S)``; rows outside ``mask`` ignored) and return the observations ``(B, D)``."""

    def observe(self) -> np.ndarray:
        """The current observations of every copy ``(B, D)`` without stepping."""

    def close(self) -> None:
        """Release what the copies hold (windows, files); the batch is not used afterwards."""


#: ``factory(n)`` -> a ``BatchEnv`` of ``n`` copies: how the samplers get env batches of the size they need
BatchEnvFactory = Callable[[int], BatchEnv]

"""Pendulum-v1 as a NumPy batch: B copies in one ``(B, 2)`` array, the samplers' fast ``BatchEnv``.

The dynamics are Gymnasium's ``PendulumEnv.step`` (gymnasium/envs/classic_control/pendulum.py)
operation for operation, including its dtypes: the torque ``u`` is the float32 action clipped to
``[-2, 2]``, ``3.0 * u`` is then a float32 product under NumPy >= 2 (a float64 one under NumPy 1.x,
see :data:`~sb3_hlsl.envs.continuous_batch.NEP50`) and everything else is float64, so a batch copy
and Gymnasium's env follow bit-identical trajectories from the same state. The reward is not
computed: HLSL learns skills without it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from sb3_hlsl.envs.continuous_batch import NEP50, ContinuousBatchEnv
from sb3_hlsl.envs.descriptor import PENDULUM_DESCRIPTOR, EnvDescriptor

__all__ = [
    "DT",
    "GRAVITY",
    "LENGTH",
    "MASS",
    "MAX_EPISODE_STEPS",
    "MAX_SPEED",
    "MAX_TORQUE",
    "RESET_HIGH",
    "BatchPendulum",
    "pendulum_observe",
    "pendulum_step",
]

# PendulumEnv's constants (its __init__); g is its one constructor argument.
MAX_SPEED = 8
MAX_TORQUE = 2.0
DT = 0.05
GRAVITY = 10.0
MASS = 1.0
LENGTH = 1.0
#: reset: th ~ U(-pi, pi), thdot ~ U(-1, 1) (PendulumEnv.reset's DEFAULT_X, DEFAULT_Y)
RESET_HIGH = np.array([np.pi, 1.0])
#: Pendulum-v1's registered TimeLimit
MAX_EPISODE_STEPS = 200


def pendulum_step(state: np.ndarray, actions: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """One Pendulum step for every row: ``state (B, 2)`` float64 ``[th, thdot]``, ``actions (B, 1)`` float32.

    Returns a new ``(B, 2)`` float64 array. ``actions`` outside ``[-2, 2]`` are clipped, as in
    Gymnasium; they must already be float32 (the dtype decides the rounding of the torque term).
    """
    th, thdot = state[:, 0], state[:, 1]
    # Gymnasium's np.clip(u, -2.0, 2.0)[0] on the float32 action (minimum/maximum: the same, and cheaper).
    u = np.minimum(np.maximum(actions[:, 0], -MAX_TORQUE), MAX_TORQUE)
    # Gymnasium: 3.0 / (m * l**2) * u with u a float32 scalar: float32 under NEP 50, float64 before.
    torque = (np.float32(3.0 / (MASS * LENGTH**2)) * u) if NEP50 else (3.0 / (MASS * LENGTH**2)) * u.astype(np.float64)
    newthdot = thdot + (3 * g / (2 * LENGTH) * np.sin(th) + torque) * DT
    newthdot = np.minimum(np.maximum(newthdot, -MAX_SPEED), MAX_SPEED)
    out = np.empty_like(state)
    out[:, 0] = th + newthdot * DT
    out[:, 1] = newthdot
    return out


def pendulum_observe(state: np.ndarray) -> np.ndarray:
    """``(B, 3)`` float32 ``[cos th, sin th, thdot]`` (each computed in float64, then cast, as Gymnasium does)."""
    th = state[:, 0]
    obs = np.empty((state.shape[0], 3), dtype=np.float32)
    obs[:, 0] = np.cos(th)
    obs[:, 1] = np.sin(th)
    obs[:, 2] = state[:, 1]
    return obs


class BatchPendulum(ContinuousBatchEnv):
    """B copies of Gymnasium's ``PendulumEnv`` (Pendulum-v1) in one ``(B, 2)`` float64 array.

    State ``[th, thdot]`` (th unbounded, as in Gymnasium: it is never wrapped to [-pi, pi]),
    observation ``[cos th, sin th, thdot]`` float32, action ``(B, 1)`` float torque in
    ``[-2, 2]`` (cast to float32, then clipped). The env never terminates; only
    ``max_episode_steps`` ends an episode (Pendulum-v1 registers 200). All other semantics are
    those of :class:`~sb3_hlsl.envs.continuous_batch.ContinuousBatchEnv`.

    :param num_envs: number of copies B.
    :param g: gravity, ``PendulumEnv``'s constructor argument.
    :param seed: seed of the reset generator.
    :param max_episode_steps: optional per-copy step limit (None: none).
    """

    state_names = ("th", "thdot")

    def __init__(
        self,
        num_envs: int,
        g: float = GRAVITY,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> None:
        if not isinstance(g, (int, float, np.integer, np.floating)) or not np.isfinite(g):
            raise ValueError(f"g must be a finite number, got {g!r}")
        self.g = float(g)
        # The spaces PendulumEnv builds.
        high = np.array([1.0, 1.0, MAX_SPEED], dtype=np.float32)
        self.observation_space = spaces.Box(low=-high, high=high, dtype=np.float32)
        self.action_space = spaces.Box(low=-MAX_TORQUE, high=MAX_TORQUE, shape=(1,), dtype=np.float32)
        super().__init__(num_envs, seed=seed, max_episode_steps=max_episode_steps)

    @classmethod
    def from_env(
        cls,
        env: gym.Env,
        num_envs: int,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> BatchPendulum:
        """A batch with the gravity of ``env`` (a ``PendulumEnv``, possibly wrapped).

        The time limit is NOT read from ``env`` (pass it; :func:`~sb3_hlsl.envs.batch.make_batch_env`
        takes it from the wrapper chain). Raises if ``env``'s other constants were changed, since the
        twin would then follow different dynamics.
        """
        base = env.unwrapped
        if not isinstance(base, PendulumEnv):
            raise TypeError(f"from_env needs a PendulumEnv (possibly wrapped), got {type(base).__name__}")
        expected = {"max_speed": MAX_SPEED, "max_torque": MAX_TORQUE, "dt": DT, "m": MASS, "l": LENGTH}
        changed = {k: getattr(base, k) for k, v in expected.items() if getattr(base, k) != v}
        if changed:
            raise ValueError(f"BatchPendulum has Pendulum-v1's constants {expected}; the env has {changed}")
        return cls(num_envs, g=base.g, seed=seed, max_episode_steps=max_episode_steps)

    def __repr__(self) -> str:
        return f"BatchPendulum(num_envs={self.num_envs}, g={self.g:g}, max_episode_steps={self.max_episode_steps})"

    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        """:data:`~sb3_hlsl.envs.descriptor.PENDULUM_DESCRIPTOR`: all three dimensions seen, no position."""
        return PENDULUM_DESCRIPTOR

    def _sample_states(self, k: int) -> np.ndarray:
        # PendulumEnv.reset: self.np_random.uniform(low=-high, high=high), one (2,) draw per reset.
        return self._rng.uniform(low=-RESET_HIGH, high=RESET_HIGH, size=(k, 2))

    def _dynamics(self, state: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, None]:
        return pendulum_step(state, actions, self.g), None

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return pendulum_observe(state)

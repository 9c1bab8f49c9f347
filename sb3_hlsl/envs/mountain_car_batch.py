"""MountainCarContinuous-v0 as a NumPy batch: B copies in one ``(B, 2)`` array, the samplers' fast ``BatchEnv``.

Gymnasium's ``Continuous_MountainCarEnv.step`` (gymnasium/envs/classic_control/continuous_mountain_car.py)
works on scalars whose dtypes change along the way, and its results depend on them:

- it stores its state as **float32** after every step, but a reset (or a state written from outside)
  is float64, so the first step after a reset runs in float64 and every later one in float32;
- the force is ``min(max(action[0], -1.0), 1.0)``: the float32 action when it is inside the box,
  the Python float -1.0 / 1.0 when it was clipped, and ``force * power`` inherits that dtype;
- under NumPy >= 2 (NEP 50) a float32 scalar combined with a Python float stays float32 (the Python
  float is rounded to float32 first), also in comparisons; NumPy 1.x promoted to float64.

:func:`mountain_car_step` reproduces all of it row by row, so a batch copy and Gymnasium's env follow
bit-identical trajectories. Which precision a row steps in is read off its values: a state whose two
numbers are float32 numbers steps in float32 (that is what the env's own post-step state is), any
other in float64. The future of a copy is therefore a function of its float64 state alone, so
``get_state`` / ``set_state`` round trips continue a trajectory exactly. The reward is not computed.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv

from sb3_hlsl.envs.continuous_batch import NEP50, ContinuousBatchEnv
from sb3_hlsl.envs.descriptor import MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR, EnvDescriptor

__all__ = [
    "GOAL_POSITION",
    "MAX_EPISODE_STEPS",
    "MAX_POSITION",
    "MAX_SPEED",
    "MIN_POSITION",
    "POWER",
    "BatchMountainCarContinuous",
    "mountain_car_step",
]

# Continuous_MountainCarEnv's constants (its __init__); goal_velocity is its constructor argument.
MIN_ACTION = -1.0
MAX_ACTION = 1.0
MIN_POSITION = -1.2
MAX_POSITION = 0.6
MAX_SPEED = 0.07
GOAL_POSITION = 0.45
POWER = 0.0015
#: reset: position ~ U(-0.6, -0.4), velocity 0
RESET_LOW, RESET_HIGH = -0.6, -0.4
#: MountainCarContinuous-v0's registered TimeLimit
MAX_EPISODE_STEPS = 999


def _advance(
    position: np.ndarray, velocity: np.ndarray, dv: np.ndarray, goal_velocity: float, dtype: type
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rest of the step in one precision: ``velocity += dv``, the clips, the wall, the goal test.

    The constants are rounded to ``dtype`` as NumPy rounds a Python float met by a ``dtype`` scalar.
    ``minimum(maximum(...))`` is Gymnasium's pair of ``if`` clips (and cheaper than ``np.clip``).
    """
    c = dtype
    velocity = np.minimum(np.maximum(velocity + dv, c(-MAX_SPEED)), c(MAX_SPEED))
    position = np.minimum(np.maximum(position + velocity, c(MIN_POSITION)), c(MAX_POSITION))
    at_wall = (position == c(MIN_POSITION)) & (velocity < 0)  # the inelastic left wall
    if at_wall.any():
        velocity = np.where(at_wall, c(0.0), velocity)
    # A velocity clipped to +-MAX_SPEED is the Python float in Gymnasium, so strictly it meets the goal
    # velocity in float64; the float32 test differs only for a goal_velocity within 3e-10 of +-0.07.
    terminated = (position >= c(GOAL_POSITION)) & (velocity >= c(goal_velocity))
    return position, velocity, terminated


def mountain_car_step(
    state: np.ndarray, actions: np.ndarray, goal_velocity: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """One MountainCarContinuous step for every row, as Gymnasium computes it (see the module docstring).

    :param state: ``(B, 2)`` float64 ``[position, velocity]``.
    :param actions: ``(B, 1)`` float32 forces, not NaN; outside ``[-1, 1]`` they are clipped, as in Gymnasium.
    :param goal_velocity: the env's ``goal_velocity``.
    :returns: ``(new_state (B, 2) float64 holding float32 numbers, terminated (B,) bool)``.
    """
    position, velocity = state[:, 0], state[:, 1]
    a = actions[:, 0]
    # force = min(max(a, -1.0), 1.0) is a Python float where it clips, and force * power then the
    # float64 +-power (the box is symmetric, so the clipped rows are |a| > 1 and take a's sign).
    clipped = np.abs(a) > MAX_ACTION
    power_64 = np.where(a > 0, MAX_ACTION * POWER, MIN_ACTION * POWER) if clipped.any() else None  # float64
    out = np.empty_like(state)

    if not NEP50:
        # NumPy 1.x: every scalar operation of Gymnasium's step promotes to float64.
        force_power = a.astype(np.float64) * POWER
        if power_64 is not None:
            force_power = np.where(clipped, power_64, force_power)
        dv = force_power - 0.0025 * np.cos(3 * position)
        pos, vel, terminated = _advance(position, velocity, dv, goal_velocity, np.float64)
        out[:, 0], out[:, 1] = pos.astype(np.float32), vel.astype(np.float32)
        return out, terminated

    # NumPy >= 2 (NEP 50): a float32 action times a Python float stays float32.
    force_power_32 = a * np.float32(POWER)
    s32 = state.astype(np.float32)
    p32, v32 = s32[:, 0], s32[:, 1]

    # float32 rows (the env's own post-step state): 3 * position is a float32 product, math.cos takes it
    # to float64, dv = force * power - 0.0025 * cos(...) is float32 (float64 when the force was clipped),
    # and velocity += dv rounds dv to float32 first.
    cos_term = 0.0025 * np.cos((np.float32(3) * p32).astype(np.float64))
    dv32 = force_power_32 - cos_term.astype(np.float32)
    if power_64 is not None:
        dv32 = np.where(clipped, (power_64 - cos_term).astype(np.float32), dv32)
    pos, vel, terminated = _advance(p32, v32, dv32, goal_velocity, np.float32)
    out[:, 0], out[:, 1] = pos, vel

    fresh = (s32 != state).any(axis=1)  # rows that are not float32 numbers: fresh from a reset or set_state
    if fresh.any():
        # Everything in float64, but the dv of an unclipped force is float32 (float32 - Python float),
        # which the float64 velocity then promotes.
        rows = np.flatnonzero(fresh)
        cos64 = 0.0025 * np.cos(3 * position[rows])
        dv64 = (force_power_32[rows] - cos64.astype(np.float32)).astype(np.float64)
        if power_64 is not None:
            dv64 = np.where(clipped[rows], power_64[rows] - cos64, dv64)
        pos64, vel64, term64 = _advance(position[rows], velocity[rows], dv64, goal_velocity, np.float64)
        out[rows, 0], out[rows, 1] = pos64.astype(np.float32), vel64.astype(np.float32)
        terminated[rows] = term64
    return out, terminated


class BatchMountainCarContinuous(ContinuousBatchEnv):
    """B copies of Gymnasium's ``Continuous_MountainCarEnv`` (MountainCarContinuous-v0) in one ``(B, 2)`` array.

    State = observation = ``[position, velocity]`` (observations float32), action ``(B, 1)`` float
    force in ``[-1, 1]`` (cast to float32, then clipped). A copy terminates when
    ``position >= 0.45`` and ``velocity >= goal_velocity`` (Gymnasium's test), or at
    ``max_episode_steps`` (MountainCarContinuous-v0 registers 999). All other semantics are those of
    :class:`~sb3_hlsl.envs.continuous_batch.ContinuousBatchEnv`.

    :param num_envs: number of copies B.
    :param goal_velocity: ``Continuous_MountainCarEnv``'s constructor argument (default 0).
    :param seed: seed of the reset generator.
    :param max_episode_steps: optional per-copy step limit (None: none).
    """

    state_names = ("position", "velocity")

    def __init__(
        self,
        num_envs: int,
        goal_velocity: float = 0.0,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> None:
        if not isinstance(goal_velocity, (int, float, np.integer, np.floating)) or not math.isfinite(goal_velocity):
            raise ValueError(f"goal_velocity must be a finite number, got {goal_velocity!r}")
        self.goal_velocity = float(goal_velocity)
        # The spaces Continuous_MountainCarEnv builds.
        self.observation_space = spaces.Box(
            low=np.array([MIN_POSITION, -MAX_SPEED], dtype=np.float32),
            high=np.array([MAX_POSITION, MAX_SPEED], dtype=np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(low=MIN_ACTION, high=MAX_ACTION, shape=(1,), dtype=np.float32)
        super().__init__(num_envs, seed=seed, max_episode_steps=max_episode_steps)

    @classmethod
    def from_env(
        cls,
        env: gym.Env,
        num_envs: int,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> BatchMountainCarContinuous:
        """A batch with the goal velocity of ``env`` (a ``Continuous_MountainCarEnv``, possibly wrapped).

        The time limit is NOT read from ``env`` (pass it; :func:`~sb3_hlsl.envs.batch.make_batch_env`
        takes it from the wrapper chain). Raises if ``env``'s other constants were changed.
        """
        base = env.unwrapped
        if not isinstance(base, Continuous_MountainCarEnv):
            raise TypeError(
                f"from_env needs a Continuous_MountainCarEnv (possibly wrapped), got {type(base).__name__}"
            )
        expected = {
            "min_action": MIN_ACTION, "max_action": MAX_ACTION, "min_position": MIN_POSITION,
            "max_position": MAX_POSITION, "max_speed": MAX_SPEED, "goal_position": GOAL_POSITION, "power": POWER,
        }
        changed = {k: getattr(base, k) for k, v in expected.items() if getattr(base, k) != v}
        if changed:
            raise ValueError(
                f"BatchMountainCarContinuous has MountainCarContinuous-v0's constants {expected}; the env has {changed}"
            )
        return cls(num_envs, goal_velocity=base.goal_velocity, seed=seed, max_episode_steps=max_episode_steps)

    def __repr__(self) -> str:
        return (
            f"BatchMountainCarContinuous(num_envs={self.num_envs}, goal_velocity={self.goal_velocity:g}, "
            f"max_episode_steps={self.max_episode_steps})"
        )

    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        """:data:`~sb3_hlsl.envs.descriptor.MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR`: both dims seen, position 0."""
        return MOUNTAIN_CAR_CONTINUOUS_DESCRIPTOR

    def _sample_states(self, k: int) -> np.ndarray:
        # Continuous_MountainCarEnv.reset: np.array([self.np_random.uniform(low=-0.6, high=-0.4), 0]).
        states = np.zeros((k, 2))
        states[:, 0] = self._rng.uniform(low=RESET_LOW, high=RESET_HIGH, size=k)
        return states

    def _dynamics(self, state: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return mountain_car_step(state, actions, self.goal_velocity)

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return state.astype(np.float32)

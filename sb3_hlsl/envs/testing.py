"""Small deterministic envs for tests: they exercise code paths CartPole-mod cannot (other sizes).

HLSL's code must not assume 4 observation dimensions or 2 actions; :class:`ToyEnv6x3` has 6 and 3,
simple linear dynamics, and the ``get_state`` / ``set_state`` methods that
:class:`~sb3_hlsl.envs.batch.GymBatchEnv` uses to save and restore copies.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = ["ToyEnv6x3"]


class ToyEnv6x3(gym.Env[np.ndarray, np.int64]):
    """A 6-dimensional point that each of 3 actions pushes along its own direction.

    State = observation (float64 internally, float32 out), ``s' = 0.95 * s + 0.1 * e(action) + drift``
    where ``e(a)`` is a fixed unit-ish direction per action and ``drift`` couples neighbouring
    dimensions, so trajectories depend on every past action. Reset draws ``s`` uniformly from
    ``[-0.1, 0.1]^6``. Terminates when any ``|s_i| > limit``; reward is 1 per step.
    All dimensions are visible to the networks (no ``x`` to drop).

    :param limit: termination bound on every coordinate.
    :param render_mode: unused (accepted so ``gym.make(..., render_mode=...)`` works).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012  (Gymnasium's convention)

    obs_dim = 6
    n_actions = 3
    #: every dimension seen; no position and no pole angle (travel metrics and the atlas's angle are skipped)
    hlsl_descriptor = EnvDescriptor(network_obs_indices=tuple(range(6)))

    _DIRECTIONS = np.array(
        [
            [1.0, 0.5, 0.0, -0.5, 0.0, 0.2],
            [-1.0, 0.0, 0.5, 0.0, 0.5, 0.2],
            [0.0, -0.5, -0.5, 0.5, -0.5, -0.4],
        ]
    )

    def __init__(self, limit: float = 1.0, render_mode: str | None = None) -> None:
        self.limit = float(limit)
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(self.n_actions)
        bound = 2 * self.limit
        self.observation_space = spaces.Box(-bound, bound, (self.obs_dim,), dtype=np.float32)
        self.state: np.ndarray | None = None

    def _obs(self) -> np.ndarray:
        assert self.state is not None
        return self.state.astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.1, 0.1, size=(self.obs_dim,))
        return self._obs(), {}

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}: ToyEnv6x3 takes 0, 1 or 2")
        if self.state is None:
            raise RuntimeError("Call reset() before step().")
        s = self.state
        self.state = 0.95 * s + 0.1 * self._DIRECTIONS[int(action)] + 0.05 * np.roll(s, 1)
        terminated = bool(np.any(np.abs(self.state) > self.limit))
        return self._obs(), 1.0, terminated, False, {}

    def get_state(self) -> np.ndarray:
        if self.state is None:
            raise RuntimeError("Call reset() before get_state().")
        return self.state.copy()

    def set_state(self, state: np.ndarray) -> np.ndarray:
        arr = np.asarray(state, dtype=np.float64)
        if arr.shape != (self.obs_dim,):
            raise ValueError(f"state must have shape ({self.obs_dim},), got {arr.shape}")
        self.state = arr.copy()
        return self._obs()

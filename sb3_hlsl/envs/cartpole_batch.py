"""CartPole-mod as a NumPy batch: B copies in one ``(B, 4)`` array, the samplers' fast ``BatchEnv``.

The dynamics are :func:`~sb3_hlsl.envs.cartpole_physics.cartpole_update`, shared with the
Gymnasium env :class:`~sb3_hlsl.envs.cartpole_env.CartPoleModEnv`, so a batch copy and a single
env follow bit-identical trajectories.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_hlsl.envs.base import check_mask
from sb3_hlsl.envs.cartpole_env import CartPoleModEnv
from sb3_hlsl.envs.cartpole_physics import (
    RESET_BOUND,
    STATE_DIM,
    cartpole_descriptor,
    cartpole_observation_space,
    cartpole_step,
    cartpole_terminated,
    check_thresholds,
)
from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = ["BatchCartPoleMod"]


class BatchCartPoleMod:
    """B copies of :class:`CartPoleModEnv` in one ``(B, 4)`` float64 array (implements ``BatchEnv``).

    The samplers step hundreds to thousands of copies per call for hundreds of steps, so one
    vectorised NumPy update replaces B Python-level env steps (throughput: ``benchmarks/bench_env.py``).

    Semantics (shared with :class:`~sb3_hlsl.envs.batch.GymBatchEnv`):

    - only copies in ``mask`` are stepped; the others keep their state and report ``terminated=False``;
    - a copy that ended (crossed a limit, or hit ``max_episode_steps``) is frozen: it is never stepped
      again until :meth:`reset` or :meth:`set_state`, and stepping it inside the mask reports
      ``terminated=True`` again with an unchanged observation;
    - ``max_episode_steps`` (None = no limit) mirrors the ``TimeLimit`` wrapper: a copy ends when it
      has taken that many steps since its last reset/set_state (truncation counts as an end);
    - resets draw from one ``np.random.Generator``; with ``num_envs=1`` and the same seed the reset
      states equal those of ``CartPoleModEnv.reset(seed=...)``.

    :param num_envs: number of copies B.
    :param theta_threshold_radians: angle limit, as in :class:`CartPoleModEnv`.
    :param x_threshold: position limit, as in :class:`CartPoleModEnv`.
    :param seed: seed of the reset generator.
    :param max_episode_steps: optional per-copy step limit (see above).
    """

    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        """The same facts as :attr:`CartPoleModEnv.hlsl_descriptor`."""
        return cartpole_descriptor(self.theta_threshold_radians)

    def __init__(
        self,
        num_envs: int,
        theta_threshold_radians: float = math.pi / 4,
        x_threshold: float = 1000.0,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        check_thresholds(theta_threshold_radians, x_threshold)
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or a positive integer, got {max_episode_steps!r}"
            )
        self.num_envs = int(num_envs)
        self.theta_threshold_radians = float(theta_threshold_radians)
        self.x_threshold = float(x_threshold)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.action_space = spaces.Discrete(2)
        self.observation_space = cartpole_observation_space(self.theta_threshold_radians, self.x_threshold)

        b = self.num_envs
        self._state = np.zeros((b, STATE_DIM), dtype=np.float64)
        self._next = np.empty((b, STATE_DIM), dtype=np.float64)
        self._ended = np.zeros(b, dtype=bool)
        self._valid = np.zeros(b, dtype=bool)  # copies that have been reset or written
        self._all_valid = False
        self._any_ended = False
        self._steps = np.zeros(b, dtype=np.int64)
        self._no_term = np.zeros(b, dtype=bool)
        self._rng = np.random.default_rng(seed)

    @classmethod
    def from_env(
        cls,
        env: gym.Env,
        num_envs: int,
        seed: int | None = None,
        max_episode_steps: int | None = None,
    ) -> BatchCartPoleMod:
        """A batch with the thresholds of ``env`` (a :class:`CartPoleModEnv`, possibly wrapped)."""
        base = env.unwrapped
        if not isinstance(base, CartPoleModEnv):
            raise TypeError(f"from_env needs a CartPoleModEnv (possibly wrapped), got {type(base).__name__}")
        return cls(
            num_envs,
            theta_threshold_radians=base.theta_threshold_radians,
            x_threshold=base.x_threshold,
            seed=seed,
            max_episode_steps=max_episode_steps,
        )

    def __repr__(self) -> str:
        return (
            f"BatchCartPoleMod(num_envs={self.num_envs}, theta_threshold_radians="
            f"{self.theta_threshold_radians:.6g}, x_threshold={self.x_threshold:g}, "
            f"max_episode_steps={self.max_episode_steps})"
        )

    # ------------------------------------------------------------------ validation
    def _check_mask(self, mask: np.ndarray | None) -> np.ndarray | None:
        return check_mask(mask, self.num_envs)

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            raise ValueError(
                f"actions must have shape ({self.num_envs},) (one action per copy), got shape {a.shape}"
            )
        if a.dtype.kind not in "iub":
            raise ValueError(f"actions must be integers in {{0, 1}}, got dtype {a.dtype}")
        if a.dtype.kind != "b" and a.size and (a.min() < 0 or a.max() > 1):
            bad = a[(a < 0) | (a > 1)]
            raise ValueError(
                "actions must be in {0, 1} (0 = push left, 1 = push right), "
                f"got values {np.unique(bad)[:10]}"
            )
        return a

    def _check_states(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states)
        if s.shape != (self.num_envs, STATE_DIM):
            raise ValueError(
                f"states must have shape ({self.num_envs}, {STATE_DIM}) "
                f"(x, x_dot, theta, theta_dot per copy), got shape {s.shape}"
            )
        if s.dtype.kind not in "fiu":
            raise ValueError(f"states must be a float array, got dtype {s.dtype}")
        return s.astype(np.float64, copy=False)

    def _require_valid(self, mask: np.ndarray | None, what: str) -> None:
        if self._all_valid:
            return
        bad = ~self._valid if mask is None else mask & ~self._valid
        if bad.any():
            raise RuntimeError(
                f"{what}: copies {np.flatnonzero(bad)[:10].tolist()} have not been reset; call reset() or "
                "set_state() first"
            )

    # ------------------------------------------------------------------ BatchEnv interface
    def seed(self, seed: int | None) -> None:
        """Re-seed the reset generator (``np.random.default_rng(seed)``)."""
        self._rng = np.random.default_rng(seed)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Draw fresh start states for the copies in ``mask`` (all if None); return all observations."""
        m = self._check_mask(mask)
        if m is None:
            self._state[:] = self._rng.uniform(-RESET_BOUND, RESET_BOUND, size=(self.num_envs, STATE_DIM))
            self._mark_started(None)
        else:
            k = int(np.count_nonzero(m))
            if k:
                self._state[m] = self._rng.uniform(-RESET_BOUND, RESET_BOUND, size=(k, STATE_DIM))
                self._mark_started(m)
        return self.observe()

    def _mark_started(self, m: np.ndarray | None) -> None:
        if m is None:
            self._ended[:] = False
            self._valid[:] = True
            self._steps[:] = 0
        else:
            self._ended[m] = False
            self._valid[m] = True
            self._steps[m] = 0
        self._any_ended = bool(self._ended.any())
        self._all_valid = bool(self._valid.all())

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Step the copies in ``mask`` (all if None) that have not ended; see the class docstring."""
        a = self._check_actions(actions)
        m = self._check_mask(mask)
        self._require_valid(m, "step")
        state = self._state
        if m is None and not self._any_ended:
            # Hot path: every copy steps; write in place.
            cartpole_step(state, a, out=state)
            terminated = cartpole_terminated(state, self.theta_threshold_radians, self.x_threshold)
            if self.max_episode_steps is not None:
                self._steps += 1
                terminated |= self._steps >= self.max_episode_steps
            self._ended = terminated.copy()
            self._any_ended = bool(terminated.any())
            return state.astype(np.float32), terminated

        # Masked path: compute every copy (vectorised), keep only the active ones.
        active = ~self._ended if m is None else m & ~self._ended
        nxt = cartpole_step(state, a, out=self._next)
        np.copyto(state, nxt, where=active[:, None])
        ended_now = active & cartpole_terminated(state, self.theta_threshold_radians, self.x_threshold)
        if self.max_episode_steps is not None:
            self._steps += active
            ended_now |= active & (self._steps >= self.max_episode_steps)
        self._ended |= ended_now
        self._any_ended = bool(self._ended.any())
        terminated = self._ended.copy() if m is None else self._ended & m
        return state.astype(np.float32), terminated

    def get_state(self) -> np.ndarray:
        """``(B, 4)`` float64 copy of every copy's ``(x, x_dot, theta, theta_dot)``."""
        self._require_valid(None, "get_state")
        return self._state.copy()

    def set_state(self, states: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Write ``states`` into the copies in ``mask`` (a new episode for them); return all observations."""
        s = self._check_states(states)
        m = self._check_mask(mask)
        rows = s if m is None else s[m]
        if not np.all(np.isfinite(rows)):
            raise ValueError("states must be finite (rows selected by mask)")
        if m is None:
            self._state[:] = s
        else:
            self._state[m] = rows
        self._mark_started(m)
        return self.observe()

    def observe(self) -> np.ndarray:
        """``(B, 4)`` float32 observations; copies never reset read as zeros."""
        return self._state.astype(np.float32)

    def close(self) -> None:
        """Nothing to release (one NumPy array); part of the ``BatchEnv`` interface."""

    @property
    def ended(self) -> np.ndarray:
        """Copy of the per-copy 'ended and frozen' flags."""
        return self._ended.copy()

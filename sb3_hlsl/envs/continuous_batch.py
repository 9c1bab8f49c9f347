"""What the NumPy twins of Gymnasium's continuous-action envs share: Box actions, masks, ends, time limits.

:class:`~sb3_hlsl.envs.pendulum_batch.BatchPendulum` and
:class:`~sb3_hlsl.envs.mountain_car_batch.BatchMountainCarContinuous` differ only in their state
size, reset distribution, dynamics and observation; the ``BatchEnv`` bookkeeping (which copies are
valid, which have ended, the per-copy step counters of ``max_episode_steps``) is the same and lives
in :class:`ContinuousBatchEnv`, with exactly the semantics of
:class:`~sb3_hlsl.envs.cartpole_batch.BatchCartPoleMod`.

:func:`check_box_actions` is also used by :class:`~sb3_hlsl.envs.batch.GymBatchEnv`, so every
``BatchEnv`` with a ``Box`` action space accepts and casts actions the same way.

Bit-exactness with Gymnasium depends on NumPy's promotion rules: Gymnasium's envs mix float32
scalars (the action) with Python floats, which stay float32 under NumPy >= 2 (NEP 50) but were
promoted to float64 by NumPy 1.x. :data:`NEP50` says which rules this NumPy follows; the twins'
dynamics branch on it.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from sb3_hlsl.envs.base import check_mask
from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = ["NEP50", "ContinuousBatchEnv", "check_box_actions"]

#: True under NumPy >= 2: ``np.float32(x) * 3.0`` stays float32 (NEP 50); NumPy 1.x gave float64.
NEP50: bool = np.lib.NumpyVersion(np.__version__) >= "2.0.0"


def check_box_actions(actions: np.ndarray, num_envs: int, space: spaces.Box) -> np.ndarray:
    """Validate ``(B, A)`` float actions for the Box ``space`` and cast them to ``space.dtype``.

    The cast is what makes every caller equal: a Gymnasium env receives actions of its space's dtype
    (float32) from ``action_space.sample()`` or SB3, and its arithmetic depends on that dtype. Values
    outside the box are allowed (the env clips them, as Gymnasium's does); NaN is refused, because
    Gymnasium's envs would silently turn the state into NaN.
    """
    a = np.asarray(actions)
    shape = (num_envs, *space.shape)
    if a.shape != shape:
        raise ValueError(
            f"actions must have shape {shape} (one {space.shape}-vector per copy for the action space "
            f"{space}), got shape {a.shape}"
        )
    if a.dtype.kind != "f":
        raise ValueError(f"actions must be a float array for the action space {space}, got dtype {a.dtype}")
    if a.dtype != space.dtype:
        with np.errstate(over="ignore"):  # |a| beyond float32's range becomes +-inf, which the env clips
            a = a.astype(space.dtype)
    if np.isnan(a.min()):  # one reduction; NaN propagates through min
        raise ValueError(f"actions must not be NaN (copies {np.flatnonzero(np.isnan(a).any(axis=1))[:10].tolist()})")
    return a


class ContinuousBatchEnv:
    """B copies of a continuous-action env as one ``(B, S)`` float64 state array (implements ``BatchEnv``).

    Subclasses define ``observation_space``, ``action_space``, :attr:`hlsl_descriptor`,
    :attr:`state_names` and the three pure functions of the env: :meth:`_sample_states`,
    :meth:`_dynamics` and :meth:`_observe`. Semantics, shared with
    :class:`~sb3_hlsl.envs.cartpole_batch.BatchCartPoleMod`:

    - actions are float arrays ``(B, A)``, cast to the action space's dtype (float32); values outside
      the box are clipped by the dynamics exactly as the Gymnasium env clips them;
    - only copies in ``mask`` are stepped; the others keep their state and report ``terminated=False``;
    - a copy that ended (its env terminated, or it hit ``max_episode_steps``) is frozen until
      :meth:`reset` or :meth:`set_state`; stepping it inside the mask reports ``terminated=True``
      again with an unchanged observation;
    - ``max_episode_steps`` (None = no limit) mirrors the ``TimeLimit`` wrapper: a copy ends when it
      has taken that many steps since its last reset/set_state (truncation counts as an end);
    - resets draw from one ``np.random.Generator``; with ``num_envs=1`` and the same seed the reset
      states equal those of the Gymnasium env's ``reset(seed=...)``, then ``reset()``, ...
    """

    observation_space: spaces.Box
    action_space: spaces.Box
    #: what the state columns are, for error messages
    state_names: tuple[str, ...] = ()

    def __init__(self, num_envs: int, seed: int | None = None, max_episode_steps: int | None = None) -> None:
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, (int, np.integer))
            or isinstance(max_episode_steps, bool)
            or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be None or a positive integer, got {max_episode_steps!r}")
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        b = self.num_envs
        self._state = np.zeros((b, len(self.state_names)), dtype=np.float64)
        self._ended = np.zeros(b, dtype=bool)
        self._valid = np.zeros(b, dtype=bool)  # copies that have been reset or written
        self._all_valid = False
        self._any_ended = False
        self._steps = np.zeros(b, dtype=np.int64)
        self._rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ the env (subclasses)
    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        """What HLSL knows about the env (see :mod:`sb3_hlsl.envs.descriptor`)."""
        raise NotImplementedError

    def _sample_states(self, k: int) -> np.ndarray:
        """``k`` start states ``(k, S)`` drawn from ``self._rng`` as the Gymnasium env's reset draws them."""
        raise NotImplementedError

    def _dynamics(self, state: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """New states ``(B, S)`` (a fresh array) and the env's own ``terminated`` (None: never) for every row."""
        raise NotImplementedError

    def _observe(self, state: np.ndarray) -> np.ndarray:
        """Observations ``(B, D)`` float32 of ``state``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ validation
    def _check_mask(self, mask: np.ndarray | None) -> np.ndarray | None:
        return check_mask(mask, self.num_envs)

    def _check_states(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states)
        shape = (self.num_envs, len(self.state_names))
        if s.shape != shape:
            raise ValueError(
                f"states must have shape {shape} ({', '.join(self.state_names)} per copy), got shape {s.shape}"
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

    def _mark_started(self, m: np.ndarray | None) -> None:
        sel = slice(None) if m is None else m
        self._ended[sel] = False
        self._valid[sel] = True
        self._steps[sel] = 0
        self._any_ended = bool(self._ended.any())
        self._all_valid = bool(self._valid.all())

    # ------------------------------------------------------------------ BatchEnv interface
    def seed(self, seed: int | None) -> None:
        """Re-seed the reset generator (``np.random.default_rng(seed)``)."""
        self._rng = np.random.default_rng(seed)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Draw fresh start states for the copies in ``mask`` (all if None); return all observations."""
        m = self._check_mask(mask)
        if m is None:
            self._state[:] = self._sample_states(self.num_envs)
        else:
            k = int(np.count_nonzero(m))
            if not k:
                return self.observe()
            self._state[m] = self._sample_states(k)
        self._mark_started(m)
        return self.observe()

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Step the copies in ``mask`` (all if None) that have not ended; see the class docstring."""
        a = check_box_actions(actions, self.num_envs, self.action_space)
        m = self._check_mask(mask)
        self._require_valid(m, "step")
        nxt, done = self._dynamics(self._state, a)
        if m is None and not self._any_ended:
            # Hot path: every copy steps.
            self._state = nxt
            terminated = np.zeros(self.num_envs, dtype=bool) if done is None else done
            if self.max_episode_steps is not None:
                self._steps += 1
                terminated |= self._steps >= self.max_episode_steps
            self._ended = terminated.copy()
            self._any_ended = bool(terminated.any())
            return self._observe(nxt), terminated

        # Masked path: every row was computed (vectorised); keep only the active ones.
        active = ~self._ended if m is None else m & ~self._ended
        np.copyto(self._state, nxt, where=active[:, None])
        ended_now = np.zeros(self.num_envs, dtype=bool) if done is None else active & done
        if self.max_episode_steps is not None:
            self._steps += active
            ended_now |= active & (self._steps >= self.max_episode_steps)
        self._ended |= ended_now
        self._any_ended = bool(self._ended.any())
        terminated = self._ended.copy() if m is None else self._ended & m
        return self.observe(), terminated

    def get_state(self) -> np.ndarray:
        """``(B, S)`` float64 copy of every copy's state."""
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
        """``(B, D)`` float32 observations of the current states (copies never reset hold zero states)."""
        return self._observe(self._state)

    def close(self) -> None:
        """Nothing to release (one NumPy array); part of the ``BatchEnv`` interface."""

    @property
    def ended(self) -> np.ndarray:
        """Copy of the per-copy 'ended and frozen' flags."""
        return self._ended.copy()

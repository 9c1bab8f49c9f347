"""The first n copies of a bigger ``BatchEnv``, as a ``BatchEnv`` of its own.

HLSL's samplers ask for env batches of many sizes (one per set layout and level), and the trainer
keeps one batch per size. For the NumPy twins that costs nothing; envpool's MuJoCo copies take
1-2 MB each and envpool does not give the memory back when a pool closes, so a Hopper run kept
11 GB of pools. :class:`BatchPrefix` lets the trainer serve a smaller request from the first
copies of a pool it already has.

It is only safe where no caller keeps a copy's state between two batches: true of HLSL's samplers
on envs without state access (every rollout starts from a reset, or continues a warm-up on the
same batch right after it), which is where the trainer uses it.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = ["BatchPrefix"]


class BatchPrefix:
    """Copies ``0 .. num_envs - 1`` of ``parent`` (implements ``BatchEnv``; closing it leaves the parent open)."""

    def __init__(self, parent: BatchEnv, num_envs: int) -> None:
        if not 1 <= num_envs <= parent.num_envs:
            raise ValueError(f"a prefix of {parent!r} needs 1 <= num_envs <= {parent.num_envs}, got {num_envs}")
        self.parent = parent
        self.num_envs = int(num_envs)
        self.observation_space: spaces.Box = parent.observation_space
        self.supports_state = bool(getattr(parent, "supports_state", True))

    def __repr__(self) -> str:
        return f"BatchPrefix({self.parent!r}, num_envs={self.num_envs})"

    @property
    def action_space(self) -> spaces.Discrete | spaces.Box:
        return self.parent.action_space

    @property
    def hlsl_descriptor(self) -> EnvDescriptor:
        return self.parent.hlsl_descriptor

    def _mask(self, mask: np.ndarray | None) -> np.ndarray:
        full = np.zeros(self.parent.num_envs, dtype=bool)
        if mask is None:
            full[: self.num_envs] = True
            return full
        m = np.asarray(mask)
        if m.dtype != np.bool_ or m.shape != (self.num_envs,):
            raise ValueError(f"mask must be a bool array of shape ({self.num_envs},), got {m.dtype} {m.shape}")
        full[: self.num_envs] = m
        return full

    def seed(self, seed: int | None) -> None:
        self.parent.seed(seed)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        return self.parent.reset(self._mask(mask))[: self.num_envs]

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        a = np.asarray(actions)
        if a.shape[:1] != (self.num_envs,):
            raise ValueError(f"actions must have one row per copy ({self.num_envs}), got shape {a.shape}")
        padded = np.zeros((self.parent.num_envs, *a.shape[1:]), dtype=a.dtype)
        padded[: self.num_envs] = a
        obs, terminated = self.parent.step(padded, self._mask(mask))
        return obs[: self.num_envs], terminated[: self.num_envs]

    def get_state(self) -> np.ndarray:
        return self.parent.get_state()[: self.num_envs]

    def set_state(self, states: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        s = np.asarray(states)
        padded = np.zeros((self.parent.num_envs, *s.shape[1:]), dtype=s.dtype)
        padded[: self.num_envs] = s
        return self.parent.set_state(padded, self._mask(mask))[: self.num_envs]

    def observe(self) -> np.ndarray:
        return self.parent.observe()[: self.num_envs]

    def close(self) -> None:
        """Nothing to release: the parent's copies belong to whoever made the parent."""

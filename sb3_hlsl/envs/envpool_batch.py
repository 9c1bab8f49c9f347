"""``BatchEnv`` over envpool's MuJoCo engine: Gymnasium's v5 locomotion envs, batched in C++.

HLSL's default schedule samples some 10^7-10^8 env steps. Gymnasium's MuJoCo envs step one copy at
a time through Python (about 2.7k Hopper steps/s here), envpool steps a whole batch in C++ threads
on the same MuJoCo physics (5-7k Hopper steps/s on this 2-core machine, 256 copies; see
``benchmarks/results/bench_env_mujoco.txt``). :func:`~sb3_hlsl.envs.batch.make_batch_env` routes
Gymnasium's ``Hopper-v5``, ``Walker2d-v5``, ``HalfCheetah-v5``, ``Ant-v5`` and ``Swimmer-v5`` here
when envpool is installed (``pip install "sb3-hlsl[mujoco]"``) and every keyword the env was made
with has an envpool counterpart of the same name; everything else goes through
:class:`~sb3_hlsl.envs.batch.GymBatchEnv`.

Two things envpool cannot do, and what HLSL does about them:

- **No state access.** envpool has no get/set of the physics state, so :meth:`get_state` and
  :meth:`set_state` raise ``NotImplementedError``. HLSL's warm starts do not need them: a warm-up
  and the skill after it run in the same copies, one after the other
  (:func:`~sb3_hlsl.sampling.rollout.warm_up_in_place`). The skill planner and the video
  renderer do need them and refuse this env with a clear error.
- **Seeds are fixed when the pool is made.** The pool is made lazily, at its first reset, from the
  seed of the last :meth:`seed` call before it; later :meth:`seed` calls cannot re-seed it (envpool
  ignores ``reset(seed=...)``), and each copy's reset stream simply continues. A run is still
  reproducible (the sequence of calls is), but a run resumed from a checkpoint makes new pools and
  so continues with other reset noise than the uninterrupted run would have.

Semantics are those of every ``BatchEnv``: only copies in ``mask`` step, an ended copy (terminated
or truncated) is frozen until :meth:`reset`, and stepping it again reports ``terminated=True`` with
an unchanged observation. Observations are cast to float32, actions to the Gymnasium env's float32
before envpool receives them as float64 (what Gymnasium's ``do_simulation`` does), so both envs
get the same controls.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_hlsl.envs.base import check_mask
from sb3_hlsl.envs.continuous_batch import check_box_actions
from sb3_hlsl.envs.descriptor import EnvDescriptor

__all__ = ["ENVPOOL_MUJOCO_IDS", "EnvpoolBatchEnv", "envpool_available", "envpool_kwargs"]

#: Gymnasium ids that envpool implements with Gymnasium's v5 semantics (same XML, rewards, ends)
ENVPOOL_MUJOCO_IDS = frozenset({"Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Swimmer-v5"})

#: Gymnasium MuJoCo keywords that only change rendering, which envpool's stepping does not do
_RENDER_KWARGS = frozenset({"render_mode", "width", "height", "camera_id", "camera_name", "default_camera_config"})

#: a time limit no rollout reaches: what "no TimeLimit" means to envpool, which always has one
_NO_LIMIT = 2**30


def envpool_available() -> bool:
    """True when envpool can be imported (the ``mujoco`` extra is installed)."""
    return importlib.util.find_spec("envpool") is not None


def envpool_kwargs(env: gym.Env) -> tuple[str, dict[str, Any]] | None:
    """``(envpool id, config)`` that reproduce ``env`` (a Gymnasium v5 MuJoCo env), or None when none does.

    None when envpool is absent, the id is not one of :data:`ENVPOOL_MUJOCO_IDS`, a wrapper changes
    what actions or observations mean, or the env was made with a keyword envpool has no field of
    the same name for (Gymnasium's ``healthy_z_range`` is envpool's ``healthy_z_min``/``_max``, say):
    such envs go through :class:`~sb3_hlsl.envs.batch.GymBatchEnv`, which is slower but exact.
    """
    spec = env.spec
    if spec is None or spec.namespace not in (None, "sb3_hlsl"):
        return None
    base_id = f"{spec.name}-v{spec.version}"  # sb3_hlsl/Hopper-v5 is Hopper-v5 with the position observed
    if base_id not in ENVPOOL_MUJOCO_IDS or not envpool_available():
        return None
    chain: list[gym.Env] = [env]
    while isinstance(chain[-1], gym.Wrapper):
        chain.append(chain[-1].env)
    if any(isinstance(w, (gym.ActionWrapper, gym.ObservationWrapper)) for w in chain):
        return None
    base = env.unwrapped
    if env.action_space != base.action_space or env.observation_space != base.observation_space:
        return None
    import envpool

    fields = set(envpool.make_spec(base_id).config._fields)
    # How the env renders does not change its dynamics (HLSL makes its env with render_mode="rgb_array")
    kwargs = {k: v for k, v in spec.kwargs.items() if k not in _RENDER_KWARGS}
    if not set(kwargs) <= fields or not all(isinstance(v, (bool, int, float)) for v in kwargs.values()):
        return None
    return base_id, kwargs


class EnvpoolBatchEnv:
    """B copies of a Gymnasium v5 MuJoCo env stepped by envpool (implements ``BatchEnv``; no state access).

    :param env_id: a Gymnasium id in :data:`ENVPOOL_MUJOCO_IDS`.
    :param num_envs: number of copies B.
    :param seed: the pool's seed (see the module docstring: only the seed in force at the first
        reset counts).
    :param max_episode_steps: the ``TimeLimit`` to mirror; None: no limit.
    :param descriptor: what HLSL knows about the env (the Gymnasium env's, from
        :func:`~sb3_hlsl.envs.descriptor.env_descriptor`).
    :param num_threads: envpool's worker threads; None: the machine's cores, at most B.
    :param env_kwargs: the keywords the Gymnasium env was made with (:func:`envpool_kwargs`).
    """

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        seed: int | None = None,
        *,
        max_episode_steps: int | None = None,
        descriptor: EnvDescriptor | None = None,
        num_threads: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        if env_id not in ENVPOOL_MUJOCO_IDS:
            raise ValueError(f"EnvpoolBatchEnv serves {sorted(ENVPOOL_MUJOCO_IDS)}, got {env_id!r}")
        if not envpool_available():
            raise ImportError(
                f"{env_id} on envpool needs the mujoco extra: pip install \"sb3-hlsl[mujoco]\" "
                "(or use GymBatchEnv, which steps Gymnasium's own env one copy at a time)"
            )
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be None or >= 1, got {max_episode_steps!r}")
        self.env_id = env_id
        self.num_envs = int(num_envs)
        self.max_episode_steps = max_episode_steps
        self.num_threads = num_threads if num_threads is not None else min(self.num_envs, os.cpu_count() or 1)
        self._env_kwargs = env_kwargs
        probe = gym.make(env_id, **env_kwargs)
        try:
            act, obs = probe.action_space, probe.observation_space
            from sb3_hlsl.envs.descriptor import env_descriptor

            self.hlsl_descriptor: EnvDescriptor = descriptor if descriptor is not None else env_descriptor(probe)
        finally:
            probe.close()
        assert isinstance(act, spaces.Box) and isinstance(obs, spaces.Box)
        self.action_space: spaces.Box = act
        self.observation_space: spaces.Box = obs
        self._pool: Any = None
        self._seed = seed
        self._obs = np.zeros((self.num_envs, obs.shape[0]), dtype=np.float32)
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._valid = np.zeros(self.num_envs, dtype=bool)

    #: envpool cannot report or set states: samplers warm up in place, the planner refuses the env
    supports_state = False

    def __repr__(self) -> str:
        return f"EnvpoolBatchEnv({self.env_id}, num_envs={self.num_envs}, num_threads={self.num_threads})"

    # ------------------------------------------------------------------ the pool
    def _make_pool(self) -> Any:
        import envpool

        seed = self._seed if self._seed is not None else int(np.random.default_rng().integers(2**31 - 1))
        return envpool.make(
            self.env_id,
            env_type="gymnasium",
            num_envs=self.num_envs,
            batch_size=self.num_envs,
            num_threads=self.num_threads,
            seed=int(seed),
            max_episode_steps=self.max_episode_steps or _NO_LIMIT,
            **self._env_kwargs,
        )

    def _check_mask(self, mask: np.ndarray | None) -> np.ndarray:
        m = check_mask(mask, self.num_envs)
        return np.ones(self.num_envs, dtype=bool) if m is None else m

    # ------------------------------------------------------------------ BatchEnv interface
    def seed(self, seed: int | None) -> None:
        """Set the pool's seed, if the pool is not made yet (envpool fixes seeds at creation)."""
        if self._pool is None:
            self._seed = seed

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset the copies in ``mask`` (all if None); return the observations of all copies."""
        m = self._check_mask(mask)
        ids = np.flatnonzero(m).astype(np.int32)
        if ids.size:
            if self._pool is None:
                self._pool = self._make_pool()
            obs, info = self._pool.reset(ids)
            self._obs[info["env_id"]] = obs
            self._ended[ids] = False
            self._valid[ids] = True
        return self._obs.copy()

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Step the copies in ``mask`` (all if None) that have not ended."""
        a = check_box_actions(actions, self.num_envs, self.action_space)
        m = self._check_mask(mask)
        bad = m & ~self._valid
        if bad.any():
            raise RuntimeError(f"step: copies {np.flatnonzero(bad)[:10].tolist()} have not been reset; call reset()")
        ids = np.flatnonzero(m & ~self._ended).astype(np.int32)
        if ids.size:
            obs, _, terminated, truncated, info = self._pool.step(a[ids].astype(np.float64), ids)
            rows = info["env_id"]
            self._obs[rows] = obs
            self._ended[rows] = np.logical_or(terminated, truncated)
        return self._obs.copy(), self._ended & m

    def get_state(self) -> np.ndarray:
        raise NotImplementedError(
            f"{self!r} cannot report its state: envpool has no state access. HLSL trains without it "
            "(warm starts run in place); the skill planner and state videos need an env with "
            "get_state/set_state"
        )

    def set_state(self, states: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError(
            f"{self!r} cannot set its state: envpool has no state access (see get_state)"
        )

    def observe(self) -> np.ndarray:
        """The last observation of every copy ``(B, D)`` (zeros for copies never reset)."""
        return self._obs.copy()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None

"""``BatchEnv`` over any Gymnasium env, and the factory that picks the fast path when there is one.

HLSL's samplers only talk to :class:`~sb3_hlsl.envs.base.BatchEnv`. CartPole-mod, Pendulum-v1 and
MountainCarContinuous-v0 have vectorised NumPy implementations
(:class:`~sb3_hlsl.envs.cartpole_mod.BatchCartPoleMod`, :class:`~sb3_hlsl.envs.pendulum_batch.BatchPendulum`,
:class:`~sb3_hlsl.envs.mountain_car_batch.BatchMountainCarContinuous`); Gymnasium's v5 MuJoCo
locomotion envs step on envpool's C++ engine when the ``mujoco`` extra is installed
(:class:`~sb3_hlsl.envs.envpool_batch.EnvpoolBatchEnv`); every other env with a
``Discrete`` or finite 1-D ``Box`` action space and a 1-D ``Box`` observation space is served by
:class:`GymBatchEnv`, which holds B ordinary env instances and steps them in a Python loop (slow,
but it works for any env). :func:`make_batch_env` chooses between them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from sb3_hlsl.envs.base import BatchEnv, check_mask
from sb3_hlsl.envs.cartpole_mod import BatchCartPoleMod, CartPoleModEnv
from sb3_hlsl.envs.continuous_batch import check_box_actions
from sb3_hlsl.envs.descriptor import EnvDescriptor, EnvFactory, env_descriptor
from sb3_hlsl.envs.envpool_batch import EnvpoolBatchEnv, envpool_kwargs
from sb3_hlsl.envs.mountain_car_batch import BatchMountainCarContinuous
from sb3_hlsl.envs.pendulum_batch import BatchPendulum

__all__ = ["GymBatchEnv", "make_batch_env", "probe_batch_env"]


_SUPPORTED = (
    "HLSL supports a Discrete or a 1-D float Box action space with finite bounds, and a 1-D Box observation space"
)


def _check_spaces(env: gym.Env) -> tuple[spaces.Discrete | spaces.Box, spaces.Box]:
    """HLSL's decoders output one categorical or one bounded vector action and read a flat vector.

    Insist on Discrete / finite 1-D float Box actions and 1-D Box observations, and say how to get there.
    """
    act, obs = env.action_space, env.observation_space
    if isinstance(act, spaces.Box):
        if len(act.shape) != 1 or not np.issubdtype(act.dtype, np.floating):
            raise TypeError(
                f"{_SUPPORTED}, but the env has the Box action space {act!r} (shape {act.shape}, dtype "
                f"{act.dtype}); wrap the env in a gymnasium.ActionWrapper that maps a flat float vector onto "
                f"it (observation_space={obs!r})"
            )
        if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
            raise TypeError(
                f"{_SUPPORTED}, but the env has the unbounded action space {act!r}: the policy's actions "
                "are squashed into the box, so every bound must be finite. Declare finite bounds with "
                "gymnasium.wrappers.TransformAction(env, lambda a: a, gymnasium.spaces.Box(low, high, "
                f"{act.shape}, np.float32)). gymnasium.wrappers.ClipAction cannot: it declares infinite bounds "
                "itself (remove it if the env has it), and RescaleAction refuses infinite components"
            )
    elif isinstance(act, (spaces.MultiDiscrete, spaces.MultiBinary)):
        raise TypeError(
            f"{_SUPPORTED}, but the env has the {type(act).__name__} action space {act!r}: one categorical "
            "action per step is needed. Wrap the env in a gymnasium.ActionWrapper that maps a single "
            "Discrete(prod of the sizes) index onto the vector of choices"
        )
    elif not isinstance(act, spaces.Discrete):
        raise TypeError(
            f"HLSL needs a Discrete action space or a 1-D Box with finite bounds, but the env has "
            f"action_space={act!r} (observation_space={obs!r})"
        )
    if isinstance(obs, spaces.Box) and len(obs.shape) > 1:
        raise TypeError(
            f"{_SUPPORTED}, but the env has the image-like observation space {obs!r} (shape {obs.shape}): "
            "HLSL's networks read a flat vector. Reduce it to features with a gymnasium.ObservationWrapper "
            "(gymnasium.wrappers.FlattenObservation makes it 1-D, pixel by pixel)"
        )
    if isinstance(obs, (spaces.Dict, spaces.Tuple)):
        raise TypeError(
            f"{_SUPPORTED}, but the env has the {type(obs).__name__} observation space {obs!r}: HLSL needs one "
            "flat 1-D Box observation space; wrap the env in gymnasium.wrappers.FlattenObservation"
        )
    if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
        raise TypeError(
            f"HLSL needs a 1-D Box observation space, but the env has observation_space={obs!r} "
            f"(action_space={act!r}); {_SUPPORTED}: gymnasium.wrappers.FlattenObservation turns "
            "Discrete / MultiDiscrete observations into a 1-D Box (one-hot)"
        )
    return act, obs


def _wrapper_chain(env: gym.Env) -> list[gym.Env]:
    chain = [env]
    while isinstance(chain[-1], gym.Wrapper):
        chain.append(chain[-1].env)
    return chain


def _time_limit(env: gym.Env) -> int | None:
    """The smallest ``TimeLimit`` in ``env``'s wrapper chain (what ends an episode first), or None."""
    limits = [w._max_episode_steps for w in _wrapper_chain(env) if isinstance(w, gym.wrappers.TimeLimit)]
    return min(limits) if limits else None


class GymBatchEnv:
    """``BatchEnv`` over B Gymnasium envs (``Discrete`` or finite 1-D ``Box`` actions, 1-D ``Box`` observations).

    ``Discrete`` actions are indices ``0 .. n-1``; ``Discrete(n, start=s)`` envs receive ``index + s``.
    ``Box`` actions are float arrays ``(B, A)``, cast to the space's dtype (float32, what the env gets
    from ``action_space.sample()``) and handed to each env as its row, unclipped: the env clips them
    as it does (Gymnasium's classic envs clip to their bounds).

    An episode of a copy *ends* when the env returns ``terminated`` OR ``truncated``: a skill rollout
    cannot continue past a time limit either, so truncation counts as an end and is reported in the
    ``terminated`` array. An ended copy is never stepped again until :meth:`reset` or
    :meth:`set_state`; stepping it inside the mask reports ``terminated=True`` with an unchanged
    observation (the same rule as :class:`~sb3_hlsl.envs.cartpole_mod.BatchCartPoleMod`).

    State save/restore (:meth:`get_state` / :meth:`set_state`) works when the unwrapped env has
    ``get_state()`` and ``set_state(state)`` methods (``set_state`` returning the observation, as
    :class:`~sb3_hlsl.envs.cartpole_mod.CartPoleModEnv` does), or for Gymnasium's classic
    ``CartPoleEnv`` (its observation is its ``state``), ``PendulumEnv`` and ``Continuous_MountainCarEnv``
    (their ``state`` attribute). :meth:`set_state` first resets the copy, so its
    wrappers (``TimeLimit`` counter, ``OrderEnforcing``) start a new episode, then writes the state
    into the unwrapped env; wrappers that transform observations are therefore not supported there.

    :param env_fn: a registered env id, or a zero-argument callable returning a new env instance.
    :param num_envs: number of copies B.
    :param seed: seed for the per-copy reset seeds (see :meth:`seed`).
    :param make_kwargs: passed to ``gym.make`` when ``env_fn`` is an id.
    """

    def __init__(
        self,
        env_fn: str | EnvFactory,
        num_envs: int,
        seed: int | None = None,
        **make_kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if isinstance(env_fn, str):
            env_id = env_fn

            def factory() -> gym.Env:
                return gym.make(env_id, **make_kwargs)

        elif callable(env_fn):
            if make_kwargs:
                raise TypeError("make_kwargs are only used with an env id; bind them in the factory instead")
            factory = env_fn
        else:
            raise TypeError(f"env_fn must be an env id or a callable returning an env, got {env_fn!r}")

        first = factory()
        try:
            act, obs = _check_spaces(first)
        except TypeError:
            first.close()
            raise
        self.envs: list[gym.Env] = [first] + [factory() for _ in range(int(num_envs) - 1)]
        self.num_envs = int(num_envs)
        self.action_space: spaces.Discrete | spaces.Box = act
        self.observation_space: spaces.Box = obs
        self.hlsl_descriptor: EnvDescriptor = env_descriptor(first)
        self._n_actions = int(act.n) if isinstance(act, spaces.Discrete) else 0
        self._action_start = int(act.start) if isinstance(act, spaces.Discrete) else 0
        self._obs = np.zeros((self.num_envs, obs.shape[0]), dtype=np.float32)
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._valid = np.zeros(self.num_envs, dtype=bool)
        self._pending_seeds: list[int | None] = [None] * self.num_envs
        self.seed(seed)

    def __repr__(self) -> str:
        spec = self.envs[0].spec
        name = spec.id if spec is not None else type(self.envs[0].unwrapped).__name__
        return f"GymBatchEnv({name}, num_envs={self.num_envs})"

    # ------------------------------------------------------------------ validation
    def _check_mask(self, mask: np.ndarray | None) -> np.ndarray:
        m = check_mask(mask, self.num_envs)
        return np.ones(self.num_envs, dtype=bool) if m is None else m

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        if isinstance(self.action_space, spaces.Box):
            return check_box_actions(actions, self.num_envs, self.action_space)
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            raise ValueError(
                f"actions must have shape ({self.num_envs},) (one action per copy), got shape {a.shape}"
            )
        if a.dtype.kind not in "iub":
            raise ValueError(f"actions must be integers in 0..{self._n_actions - 1}, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= self._n_actions):
            bad = a[(a < 0) | (a >= self._n_actions)]
            raise ValueError(f"actions must be in 0..{self._n_actions - 1}, got values {np.unique(bad)[:10]}")
        return a

    def _require_valid(self, mask: np.ndarray, what: str) -> None:
        bad = mask & ~self._valid
        if bad.any():
            raise RuntimeError(
                f"{what}: copies {np.flatnonzero(bad)[:10].tolist()} have not been reset; call reset() or "
                "set_state() first"
            )

    # ------------------------------------------------------------------ state access
    @property
    def supports_state(self) -> bool:
        """Whether :meth:`get_state` / :meth:`set_state` work for this env (see the class docstring)."""
        try:
            self._state_accessors(self.envs[0])
        except NotImplementedError:
            return False
        return True

    def _state_accessors(self, env: gym.Env) -> tuple[Callable[[], np.ndarray], Callable[[np.ndarray], Any]]:
        base = env.unwrapped
        getter, setter = getattr(base, "get_state", None), getattr(base, "set_state", None)
        if callable(getter) and callable(setter):
            return getter, setter
        if isinstance(base, CartPoleEnv):

            def get() -> np.ndarray:
                if base.state is None:
                    raise RuntimeError("CartPoleEnv has no state before reset()")
                return np.array(base.state, dtype=np.float64)

            def put(state: np.ndarray) -> np.ndarray:
                base.state = np.array(state, dtype=np.float64)
                base.steps_beyond_terminated = None
                return np.array(base.state, dtype=np.float32)

            return get, put
        if isinstance(base, (PendulumEnv, Continuous_MountainCarEnv)) and type(base) in _TWINS:
            return _classic_state_accessors(base)
        if callable(getattr(base, "set_state", None)) and hasattr(base, "data") and hasattr(base, "_get_obs"):
            return _mujoco_state_accessors(base)
        raise NotImplementedError(
            f"{type(base).__name__} cannot save/restore its state: HLSL's get_state/set_state need the "
            "unwrapped env to define get_state() -> np.ndarray (float vector) and set_state(state) -> "
            "observation. Add these two methods to the env class."
        )

    # ------------------------------------------------------------------ BatchEnv interface
    def seed(self, seed: int | None) -> None:
        """Re-seed: the next reset of copy i uses ``env.reset(seed=s_i)``, with s_i drawn from ``seed``.

        Later resets continue each env's own generator, as Gymnasium envs do. ``None`` draws fresh
        entropy.
        """
        rng = np.random.default_rng(seed)
        self._pending_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=self.num_envs)]

    def _reset_one(self, i: int) -> np.ndarray:
        seed, self._pending_seeds[i] = self._pending_seeds[i], None
        obs, _ = self.envs[i].reset(seed=seed)
        return np.asarray(obs, dtype=np.float32)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset the copies in ``mask`` (all if None); return the observations of all copies."""
        m = self._check_mask(mask)
        for i in np.flatnonzero(m):
            self._obs[i] = self._reset_one(int(i))
            self._ended[i] = False
            self._valid[i] = True
        return self._obs.copy()

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Step the copies in ``mask`` (all if None) that have not ended; see the class docstring."""
        a = self._check_actions(actions)
        m = self._check_mask(mask)
        self._require_valid(m, "step")
        box = isinstance(self.action_space, spaces.Box)
        for i in np.flatnonzero(m & ~self._ended):
            action = a[i].copy() if box else int(a[i]) + self._action_start
            obs, _, terminated, truncated, _ = self.envs[i].step(action)
            self._obs[i] = obs
            self._ended[i] = bool(terminated or truncated)
        return self._obs.copy(), self._ended & m

    def get_state(self) -> np.ndarray:
        """``(B, S)`` float64 states of every copy (see the class docstring for which envs support it)."""
        self._require_valid(np.ones(self.num_envs, dtype=bool), "get_state")
        return np.stack([np.asarray(self._state_accessors(e)[0](), dtype=np.float64) for e in self.envs])

    def set_state(self, states: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Start a new episode of each copy in ``mask`` from its row of ``states``; return all obs."""
        m = self._check_mask(mask)
        idx = np.flatnonzero(m)
        accessors = [self._state_accessors(self.envs[int(i)]) for i in idx]  # raises before any change
        s = np.asarray(states)
        if s.ndim != 2 or s.shape[0] != self.num_envs:
            raise ValueError(
                f"states must have shape ({self.num_envs}, S) (one state row per copy), got {s.shape}"
            )
        s = s.astype(np.float64, copy=False)
        for i, (_, put) in zip(idx, accessors):
            env = self.envs[int(i)]
            if any(isinstance(w, gym.ObservationWrapper) for w in _wrapper_chain(env)):
                raise NotImplementedError(
                    f"set_state cannot return the observation through the observation wrapper of {env}; "
                    "apply observation transforms outside the batch env"
                )
            # A reset first, so every wrapper (TimeLimit, OrderEnforcing, Monitor) begins a new episode.
            self._reset_one(int(i))
            obs = put(s[i].copy())
            self._obs[i] = np.asarray(obs, dtype=np.float32)
            self._ended[i] = False
            self._valid[i] = True
        return self._obs.copy()

    def observe(self) -> np.ndarray:
        """The last observation of every copy ``(B, D)`` (zeros for copies never reset)."""
        return self._obs.copy()

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _classic_state_accessors(
    base: PendulumEnv | Continuous_MountainCarEnv,
) -> tuple[Callable[[], np.ndarray], Callable[[np.ndarray], Any]]:
    """``state`` get/put for Pendulum and MountainCarContinuous, matching their NumPy twins' semantics.

    MountainCarContinuous keeps its state as float32 after a step (float64 after a reset) and steps in
    that precision, so a state of float32 numbers is written back as float32: the copy then continues
    exactly as it would have, and as :class:`BatchMountainCarContinuous` does.
    """

    def get() -> np.ndarray:
        if getattr(base, "state", None) is None:
            raise RuntimeError(f"{type(base).__name__} has no state before reset()")
        return np.array(base.state, dtype=np.float64)

    def put(state: np.ndarray) -> np.ndarray:
        s = np.array(state, dtype=np.float64)
        if isinstance(base, PendulumEnv):
            base.state = s
            base.last_u = None
            return base._get_obs()
        s32 = s.astype(np.float32)
        base.state = s32 if np.array_equal(s32, s) else s  # type: ignore[assignment]
        return s32

    return get, put


def _mujoco_state_accessors(base: Any) -> tuple[Callable[[], np.ndarray], Callable[[np.ndarray], Any]]:
    """``[qpos, qvel, qacc_warmstart]`` get/put for Gymnasium's MuJoCo envs (``MujocoEnv.set_state``).

    (qpos, qvel) alone do not determine the future where there are contacts: MuJoCo's constraint
    solver starts from the previous step's accelerations (``qacc_warmstart``), and a copy without
    them drifts from the original at its first step (1e-6 on Ant-v5). With them the copy steps
    exactly as the original. The observation is the env's own ``_get_obs()``.
    """
    nq, nv = int(base.model.nq), int(base.model.nv)

    def get() -> np.ndarray:
        return np.concatenate([base.data.qpos, base.data.qvel, base.data.qacc_warmstart]).astype(np.float64)

    def put(state: np.ndarray) -> np.ndarray:
        base.set_state(state[:nq], state[nq:nq + nv])
        base.data.qacc_warmstart[:] = state[nq + nv:nq + 2 * nv]
        return base._get_obs()

    return get, put


#: Gymnasium envs with a NumPy twin, by exact unwrapped class
_TWINS: dict[type, type[BatchPendulum] | type[BatchMountainCarContinuous]] = {
    PendulumEnv: BatchPendulum,
    Continuous_MountainCarEnv: BatchMountainCarContinuous,
}


def _fast_twin(env: gym.Env, num_envs: int, seed: int | None, time_limit: bool) -> BatchEnv | None:
    """The NumPy twin of ``env`` (possibly wrapped), or None when there is none.

    Pendulum-v1 and MountainCarContinuous-v0 get theirs only when the wrappers change neither space
    (an ``ActionWrapper`` such as RescaleAction would change what an action means): they go through
    :class:`GymBatchEnv` otherwise. The unwrapped class must be the Gymnasium class itself, not a
    subclass that may step differently.
    """
    base = env.unwrapped
    limit = _time_limit(env) if time_limit else None
    if isinstance(base, CartPoleModEnv):
        return BatchCartPoleMod.from_env(env, num_envs, seed=seed, max_episode_steps=limit)
    pool = envpool_kwargs(env)
    if pool is not None:
        pool_id, pool_kwargs = pool
        return EnvpoolBatchEnv(
            pool_id, num_envs, seed, max_episode_steps=limit, descriptor=env_descriptor(env), **pool_kwargs
        )
    twin = _TWINS.get(type(base))
    if twin is None:
        return None
    chain = _wrapper_chain(env)
    transformed = any(isinstance(w, (gym.ActionWrapper, gym.ObservationWrapper)) for w in chain)
    if transformed or env.action_space != base.action_space or env.observation_space != base.observation_space:
        return None
    return twin.from_env(env, num_envs, seed=seed, max_episode_steps=limit)


def make_batch_env(
    env: gym.Env | str | EnvFactory | BatchEnv,
    num_envs: int,
    seed: int | None = None,
    time_limit: bool = True,
) -> BatchEnv:
    """A ``BatchEnv`` of ``num_envs`` copies of ``env``.

    ``time_limit=False`` drops the ``TimeLimit`` of the NumPy fast paths: HLSL's training
    rollouts restart from set states and never need the episode cap (docs/algorithm.md, section 0.1), and a 4-level
    skill (3430 steps) is longer than CartPole-mod's 1000-step limit.

    CartPole-mod (a :class:`CartPoleModEnv`, possibly wrapped, or an id or factory that makes one) gets
    the vectorised :class:`BatchCartPoleMod` with the same thresholds; Pendulum-v1 / MountainCarContinuous-v0
    (Gymnasium's ``PendulumEnv`` / ``Continuous_MountainCarEnv``, by id, wrapped env or factory, with
    wrappers that change neither space) get :class:`BatchPendulum` / :class:`BatchMountainCarContinuous`
    with the env's ``g`` / ``goal_velocity``; Hopper / Walker2d / HalfCheetah / Ant / Swimmer-v5 get
    :class:`~sb3_hlsl.envs.envpool_batch.EnvpoolBatchEnv` when envpool is installed and reproduces
    the env's keywords (no state access there). Each fast path takes the smallest ``TimeLimit`` of the
    wrapper chain as ``max_episode_steps``. Any other env gets a :class:`GymBatchEnv` of fresh
    instances made from ``env.spec`` (or from the id / factory). A ``BatchEnv`` is returned as is if
    its size matches.
    """
    if isinstance(env, BatchEnv) and not isinstance(env, gym.Env):
        if env.num_envs != num_envs:
            raise ValueError(f"got a BatchEnv with {env.num_envs} copies, but num_envs={num_envs}")
        return env
    if isinstance(env, str):
        probe = gym.make(env)
        try:
            return make_batch_env(probe, num_envs, seed, time_limit)
        finally:
            probe.close()
    if isinstance(env, gym.Env):
        fast = _fast_twin(env, num_envs, seed, time_limit)
        if fast is not None:
            return fast
        _check_spaces(env)
        spec = env.spec
        if spec is None:
            raise ValueError(
                f"cannot make copies of {env}: it has no spec (it was not made with gym.make). "
                "Pass an env id or a factory, or build GymBatchEnv(factory, num_envs) yourself."
            )
        return GymBatchEnv(lambda: gym.make(spec), num_envs, seed=seed)
    if callable(env):
        probe = env()
        try:
            fast = _fast_twin(probe, num_envs, seed, time_limit)
        finally:
            probe.close()
        return fast if fast is not None else GymBatchEnv(env, num_envs, seed=seed)
    raise TypeError(f"make_batch_env needs a gym.Env, an env id or an env factory, got {env!r}")


@contextmanager
def probe_batch_env(env: gym.Env | str | EnvFactory | BatchEnv) -> Iterator[BatchEnv]:
    """A one-copy ``BatchEnv`` of ``env``, closed afterwards: to ask what kind of batch ``env`` makes.

    Its class (the planner's tasks are BatchCartPoleMod's), its descriptor or its state access;
    ``time_limit=False``, as the trainer's batches.
    """
    probe = make_batch_env(env, 1, time_limit=False)
    try:
        yield probe
    finally:
        probe.close()

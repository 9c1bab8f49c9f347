"""SkillWrapper: a learned skill level as a continuous action space for PPO / SAC.

One wrapper step = "run skill z of level L": the frozen level-L policy acts on the inner env for
the level's natural horizon (level 1: 7 steps, level 2: 49, level 3: 490 with the default
hierarchy), re-selecting its sub-skills every N_l steps exactly as in HLSL's training rollouts
(:class:`~sb3_hlsl.model.skill_stack.SkillStack`, the same code as ``rollout`` and ``HLSL.predict``).
Level 2 is held for 49 steps, not its 70-step training horizon, because 49 is how long a level-3
skill holds a level-2 skill; the top level runs its full horizon. ``skill_steps`` overrides both.

Action mapping onto the latent prior: HLSL's prior over every level's skills is p(z) = N(0, I) in
``latent_dim`` dimensions, and its skills were selected and trained on a percentile grid spanning
the 1st to 99th percentile of each coordinate, i.e. the square [-2.326, 2.326]^d. The action
``a`` lives in ``Box(-1, 1, (latent_dim,), float32)`` and the skill is ``z = latent_scale * a``
with ``latent_scale = 2.326`` by default, so the box is exactly that square: a uniform action is
a skill from the trained region, and SB3's Gaussian/tanh policies, which start near a = 0, start
near the prior's mode. A linear map (rather than a = Phi(z) through the normal CDF) keeps the
skill map smooth and well conditioned for the downstream agent's gradients.

Episode semantics: the skill loop stops early on ``terminated`` or ``truncated`` from the inner
env and returns both flags, the last inner observation and the last inner ``info`` merged with
``info["skill_steps"]`` (primitive steps actually run, so a TimeLimit that cuts a skill short
gives a shorter last option with ``truncated=True``) and ``info["skill"]`` (the code z).

Interrupting a skill: ``interrupt`` (a predicate of the observation, e.g.
:class:`ObservationBound`) is checked after every primitive step; where it holds, the skill ends
there and the agent decides again from that observation (``info["interrupted"]``). This is an
option's termination condition beta(s) (Sutton, Precup & Singh 1999) beside the fixed horizon:
the agent can hold skills long where they are safe and still react when one goes wrong.

Discounting: rewards inside a skill are summed (``gamma=None``); with a fixed horizon N this
matches using ``gamma_env ** N`` as the downstream agent's discount. Pass ``gamma`` to get
``sum_i gamma**i r_i`` instead; ``info["option_discount"]`` is ``gamma ** skill_steps``.

Counting env steps: put ``Monitor`` INSIDE the wrapper (``SkillWrapper(Monitor(env), ...)``) so
episode lengths count primitive steps and ``info["episode"]`` carries the true env return; SB3
then adds no outer Monitor. The downstream agent's ``num_timesteps`` counts wrapper steps; to give
it a budget in primitive steps use the :class:`PrimitiveStepBudget` callback.

The model can be an :class:`~sb3_hlsl.HLSL` instance or the path of its zip; a path is loaded on
the CPU when the wrapper is built, so it works inside ``SubprocVecEnv`` workers and as an rl-zoo
``env_wrapper`` (``sb3_hlsl.SkillWrapper: {model: path/to/hlsl.zip, level: 2}``).
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_hlsl.model.latent import DEFAULT_LATENT_SCALE
from sb3_hlsl.model.skill_stack import SkillStack

__all__ = [
    "DEFAULT_LATENT_SCALE",
    "ObservationBound",
    "PrimitiveStepBudget",
    "SkillWrapper",
    "check_interrupt",
    "check_skill_level",
    "default_skill_steps",
]

#: ``interrupt(obs) -> bool``: end the running skill after the step that produced ``obs``
Interrupt = Callable[[np.ndarray], Any]


@dataclass(frozen=True)
class ObservationBound:
    """Interrupt a skill once ``|obs[index]|`` exceeds ``bound``: ``ObservationBound(2, 0.2)``, the pole past 0.2 rad.

    It works on one observation ``(D,)`` and on a batch ``(n, D)`` (the planner's simulator), and it
    pickles, so it goes into ``SubprocVecEnv`` workers. Any callable of the same shape will do.
    """

    index: int
    bound: float

    def __post_init__(self) -> None:
        if not isinstance(self.index, int | np.integer) or isinstance(self.index, bool):
            raise TypeError(f"index must be an int (an observation dimension), got {self.index!r}")
        if not self.bound >= 0:
            raise ValueError(f"bound must be >= 0, got {self.bound!r}")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.abs(np.asarray(obs)[..., self.index]) > self.bound


def check_interrupt(interrupt: Any) -> Interrupt | None:
    """``interrupt`` if it is None or callable, else a TypeError that says what it must be."""
    if interrupt is not None and not callable(interrupt):
        raise TypeError(
            f"interrupt must be None or a callable obs -> bool (e.g. ObservationBound(2, 0.2)), got "
            f"{type(interrupt).__name__}"
        )
    return interrupt


def _interrupted(interrupt: Interrupt, obs: Any) -> bool:
    """One observation's verdict, with an error naming the problem if the predicate returns more than one."""
    verdict = np.asarray(interrupt(np.asarray(obs)))
    if verdict.size != 1:
        raise ValueError(
            f"interrupt(obs) must return one bool for one observation, got an array of shape {verdict.shape}"
        )
    return bool(verdict.reshape(()))


def check_skill_level(level: Any, n_levels: int) -> int:
    """``level`` as an int if it names a level of an ``n_levels``-level model, else a ValueError saying which do."""
    if not isinstance(level, int | np.integer) or isinstance(level, bool) or not 1 <= level <= n_levels:
        raise ValueError(f"level must be in [1, {n_levels}] for this {n_levels}-level HLSL model, got {level!r}")
    return int(level)


def default_skill_steps(n_levels: int, chunk_length: int, n_chunks: int, level: int) -> int:
    """A level's natural horizon: how long the level above holds it (7, 49), or the top level's full length."""
    if level == n_levels:
        return n_chunks * chunk_length ** (level - 1) if level > 1 else chunk_length
    return chunk_length**level


class SkillWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Expose level ``level`` of a trained HLSL model as a ``Box(-1, 1, (latent_dim,))`` action space.

    :param env: the env the model was trained on (possibly wrapped, e.g. with a task reward).
    :param model: a trained :class:`~sb3_hlsl.HLSL` or the path of its zip (loaded lazily on the
        CPU, so the wrapper can be built inside ``SubprocVecEnv`` workers and from rl-zoo yaml).
    :param level: the skill level to expose (1 .. model's n_levels).
    :param skill_steps: primitive steps per wrapper step (default: the level's natural horizon).
    :param latent_scale: z = latent_scale * action (default 2.326, the skill grid's extent).
    :param deterministic: argmax primitive actions (as in training) or sampled ones.
    :param gamma: None sums rewards; a float discounts them inside a skill.
    :param interrupt: None (a skill always runs ``skill_steps``) or a predicate of the observation
        checked after every primitive step; where it holds the skill ends early, e.g.
        ``ObservationBound(2, 0.2)``: re-decide once the pole tilts past 0.2 rad.
    """

    def __init__(
        self,
        env: gym.Env,
        model: Any,
        level: int,
        skill_steps: int | None = None,
        latent_scale: float = DEFAULT_LATENT_SCALE,
        deterministic: bool = True,
        gamma: float | None = None,
        interrupt: Interrupt | None = None,
    ) -> None:
        # The live model is recorded as is (no deep copy): ``env.spec.make()`` (Gymnasium's
        # check_env close check, vector-env re-creation) then rebuilds the wrapper around the same
        # frozen networks. Pass a path instead for a JSON/yaml-serialisable spec.
        gym.utils.RecordConstructorArgs.__init__(
            self, model=str(model) if isinstance(model, os.PathLike) else model, level=level,
            skill_steps=skill_steps, latent_scale=latent_scale, deterministic=deterministic, gamma=gamma,
            interrupt=interrupt, _disable_deepcopy=True,
        )
        gym.Wrapper.__init__(self, env)
        self.model = _load_model(model)
        hierarchy = self.model.policy.hierarchy
        n_levels = hierarchy.n_levels
        self.level = check_skill_level(level, n_levels)
        _check_compatible(env, self.model)
        cfg = hierarchy.config
        self.skill_steps = (
            default_skill_steps(n_levels, cfg.chunk_length, cfg.n_chunks, self.level) if skill_steps is None
            else int(skill_steps)
        )
        if self.skill_steps < 1:
            raise ValueError(f"skill_steps must be >= 1, got {skill_steps!r}")
        if not latent_scale > 0:
            raise ValueError(f"latent_scale must be > 0, got {latent_scale!r}")
        if gamma is not None and not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1] or None, got {gamma!r}")
        self.interrupt = check_interrupt(interrupt)
        self.latent_scale = float(latent_scale)
        self.deterministic = deterministic
        self.gamma = gamma
        self.hierarchy = hierarchy
        self.action_space = spaces.Box(-1.0, 1.0, (hierarchy.latent_dim,), np.float32)
        self._obs: np.ndarray | None = None
        self._state: np.ndarray | None = None  # the inner env's state when _obs was seen (if it has get_state)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._remember(obs)
        return obs, info

    def set_state(self, state: np.ndarray) -> np.ndarray:
        """Put the inner env in ``state`` (its ``unwrapped.set_state``) and return the new observation.

        Use this rather than ``env.unwrapped.set_state``: the wrapper keeps the last observation (the
        first primitive action of the next skill is chosen from it), and a state changed behind its
        back would make that action stale. :meth:`step` detects that case and raises.
        Only for envs whose observation is what ``set_state`` returns (CartPole-mod and reward
        wrappers on it), since the wrappers in between are not re-run.
        """
        setter = getattr(self.env.unwrapped, "set_state", None)
        if setter is None:
            raise AttributeError(f"{type(self.env.unwrapped).__name__} has no set_state method")
        obs = setter(state)
        self._remember(obs)
        return obs

    def _remember(self, obs: Any) -> None:
        self._obs = np.asarray(obs, dtype=np.float32)
        getter = getattr(self.env.unwrapped, "get_state", None)
        self._state = None if getter is None else np.array(getter(), copy=True)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        if self._state is not None and not np.array_equal(
            self.env.unwrapped.get_state(), self._state  # type: ignore[attr-defined]
        ):
            raise RuntimeError(
                "the inner env's state changed since the wrapper's last step or reset (env.unwrapped.set_state?): "
                "the first action would be chosen from a stale observation; use SkillWrapper.set_state(state)"
            )
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {np.shape(action)}")
        if not np.isfinite(a).all():
            raise ValueError(f"action contains NaN or inf: {a}")
        if np.any(np.abs(a) > 1.0 + 1e-6):
            raise ValueError(
                f"action {a} is outside the Box(-1, 1) action space; clip it (SB3's PPO/SAC do) before stepping"
            )
        z = torch.from_numpy(self.latent_scale * a).unsqueeze(0)
        stack = SkillStack(self.hierarchy, self.level, z)
        total = 0.0
        discount = 1.0
        obs: Any = self._obs
        terminated = truncated = cut = False
        info: dict[str, Any] = {}
        k = 0  # primitive steps run
        with torch.inference_mode():
            while k < self.skill_steps:
                o = torch.from_numpy(np.asarray(obs, dtype=np.float32)).unsqueeze(0)
                prim, _ = stack.act(o, self.deterministic)  # the same step as ``rollout``, ties included
                action = self.hierarchy.actions.to_env(prim.numpy())[0]
                obs, reward, terminated, truncated, info = self.env.step(
                    action if self.hierarchy.continuous else int(action)
                )
                k += 1
                total += discount * float(reward)
                if self.gamma is not None:
                    discount *= self.gamma
                if terminated or truncated:
                    break
                if self.interrupt is not None and k < self.skill_steps and _interrupted(self.interrupt, obs):
                    cut = True
                    break
        self._remember(obs)
        info = {**info, "skill_steps": k, "skill": z[0].numpy().copy(), "interrupted": cut}
        if self.gamma is not None:
            info["option_discount"] = self.gamma**k
        return obs, total, bool(terminated), bool(truncated), info


class PrimitiveStepBudget(BaseCallback):
    """Stop an SB3 agent after ``budget`` PRIMITIVE env steps, and record its training episodes.

    A downstream agent's ``num_timesteps`` counts wrapper steps (one per skill), so comparing a
    skill agent with flat RL at "equal timesteps" would give the skill agent up to 490x more env
    interaction. This callback sums ``info["skill_steps"]`` (1 for envs that do not report it, i.e.
    flat agents) over every env of the VecEnv and returns False, which ends ``learn`` at once,
    when the total reaches ``budget``: pass ``total_timesteps >= budget`` to ``learn`` and let the
    callback stop it. The total can pass ``budget`` by at most one wrapper step per env.

    With ``Monitor`` inside the wrapper, every finished episode is recorded in :attr:`episodes` as
    ``(primitive_steps_so_far, return, is_success)`` (``is_success`` None where the env has none):
    the learning curve on the primitive-step axis.

    :param budget: primitive env steps (all envs together); None only records.
    """

    def __init__(self, budget: int | None, verbose: int = 0) -> None:
        super().__init__(verbose)
        if budget is not None and budget < 1:
            raise ValueError(f"budget must be >= 1 primitive steps or None, got {budget!r}")
        self.budget = budget
        self.primitive_steps = 0
        self.episodes: list[tuple[int, float, bool | None]] = []

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            self.primitive_steps += int(info.get("skill_steps", 1))
            episode = info.get("episode")
            if episode is not None:
                success = info.get("is_success")
                self.episodes.append(
                    (self.primitive_steps, float(episode["r"]), None if success is None else bool(success))
                )
        self.logger.record("time/primitive_steps", self.primitive_steps)
        return self.budget is None or self.primitive_steps < self.budget


def _load_model(model: Any) -> Any:
    from sb3_hlsl.hlsl import HLSL

    if isinstance(model, HLSL):
        return model
    if isinstance(model, str | os.PathLike):
        return HLSL.load(pathlib.Path(model), device="cpu")
    raise TypeError(f"model must be an HLSL instance or the path of a saved HLSL zip, got {type(model).__name__}")


def _check_compatible(env: gym.Env, model: Any) -> None:
    obs_space, act_space = env.observation_space, env.action_space
    same_actions = (
        isinstance(act_space, spaces.Discrete) and isinstance(model.action_space, spaces.Discrete)
        and int(act_space.n) == int(model.action_space.n)
    ) or (
        isinstance(act_space, spaces.Box) and isinstance(model.action_space, spaces.Box)
        and act_space.shape == model.action_space.shape
        and np.array_equal(act_space.low, model.action_space.low)
        and np.array_equal(act_space.high, model.action_space.high)
    )
    if not same_actions:
        raise ValueError(
            f"the wrapped env's action space {act_space} differs from the model's {model.action_space}: "
            "wrap the env the HLSL model was trained on"
        )
    if not isinstance(obs_space, spaces.Box) or obs_space.shape != model.observation_space.shape:
        raise ValueError(
            f"the wrapped env's observation space {obs_space} differs from the model's {model.observation_space}: "
            "wrap the env the HLSL model was trained on"
        )

"""Downstream tasks on CartPole-mod: rewards that need the cart to travel (or go and stay) with the pole up.

HLSL learns its skills with no reward; these tasks measure whether those skills help a downstream
agent (:class:`~sb3_hlsl.wrappers.SkillWrapper` + PPO/SAC) compared with flat RL on the primitive
actions. Both are reward wrappers on top of an unchanged CartPole-mod: the observation and action
spaces and the dynamics are CartPole-mod's, so a model trained on CartPole-mod accepts them, and
the pole still falls (``terminated``) past 45 degrees. Definitions (fixed; see docs/benchmarks.md):

``CartPole-mod-travel`` (:class:`TravelTask`, sparse)
    Reward +1 on the first step with ``x >= 10`` m (the cart starts within 0.05 m of 0) while the
    pole is still up; that step ends the episode (``terminated=True``, ``info["is_success"]=True``).
    A negative ``target_x`` (``gym.make("CartPole-mod-travel", target_x=-10.0)``) asks for
    ``x <= target_x`` instead: the same task to the left.
    Every other step gives 0. The episode also ends when the pole falls (failure) or after 1000
    steps (20 s, ``truncated``; failure). The cart must average >= 0.5 m/s, which needs a sustained
    lean-and-push while balancing; random primitive actions drop the pole in ~20-30 steps and never
    see a reward, so flat PPO gets no signal unless it stumbles on the goal.

``CartPole-mod-speed`` (:class:`TargetSpeedTask`, shaped)
    Reward ``exp(-0.5 * ((x_dot - 1.0) / 0.25) ** 2)`` per step (1 at exactly +1 m/s, 0.61 at
    +-0.25 m/s off, 3e-4 standing still), 0 on the step the pole falls. Episode: 1000 steps or
    until the pole falls. ``info["is_success"]`` becomes True once 500 steps (10 s) of the
    episode had ``|x_dot - 1.0| <= 0.25`` and stays True. Standing still earns almost nothing, so
    balancing alone is not a local optimum; the agent must speed up to 1 m/s and hold it.

``CartPole-mod-hold`` (:class:`PositionHoldTask`, shaped)
    Go to ``x* = 3`` m and stay there with the pole up. Reward per step
    ``exp(-0.5 * ((x - 3) / 1.0) ** 2)`` while ``|theta| <= 0.2`` rad, else 0; 0 on the step the pole
    falls. Episode: 1000 steps or until the pole falls. ``info["is_success"]`` becomes True once 500
    steps (10 s) had ``|x - 3| <= 0.5`` with the pole up, and stays True. Balancing in place earns
    0.011 per step (11 per episode); the hand-written controller of
    :mod:`sb3_hlsl.envs.controllers` scores about 905, the ceiling.

``CartPole-mod-hold-sparse`` (:class:`PositionHoldTask` with ``sparse=True``)
    The same goal with reward only inside the band: +1 per upright step with ``|x - 3| <= 0.5``,
    0 everywhere else. Nothing pays on the way there, so the agent must find the band first.

``info["is_success"]`` is in every step's info (False until success), so SB3's ``Monitor`` /
``evaluate_policy`` and the success-rate logger read it at the episode's last step whichever wrapper
ended the episode. Both tasks read ``x`` and ``x_dot`` from the observation, so they also work on
wrapped envs and on the eval variant; use :meth:`CartPoleModEnv.set_state` on ``env.unwrapped`` to
place the cart for tests.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from sb3_hlsl.envs.cartpole_mod import CartPoleModEnv

__all__ = [
    "HOLD_TASK_ID",
    "SPARSE_HOLD_TASK_ID",
    "SPEED_TASK_ID",
    "TRAVEL_TASK_ID",
    "PositionHoldTask",
    "TargetSpeedTask",
    "TravelTask",
    "hold_reward",
    "make_hold_env",
    "make_sparse_hold_env",
    "make_speed_env",
    "make_travel_env",
    "travel_reached",
]

TRAVEL_TASK_ID = "CartPole-mod-travel"
SPEED_TASK_ID = "CartPole-mod-speed"
HOLD_TASK_ID = "CartPole-mod-hold"
SPARSE_HOLD_TASK_ID = "CartPole-mod-hold-sparse"
#: every task keeps CartPole-mod's 1000-step episode
TASK_EPISODE_STEPS = 1000


def _check_positive(name: str, value: float) -> float:
    if not (isinstance(value, int | float | np.integer | np.floating) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return float(value)


def _check_cartpole_obs(env: gym.Env, task: str) -> None:
    space = env.observation_space
    if not isinstance(space, gym.spaces.Box) or space.shape != (4,):
        raise ValueError(f"{task} needs a CartPole-mod observation (x, x_dot, theta, theta_dot), got {space}")


def travel_reached(obs: np.ndarray, target_x: float) -> np.ndarray:
    """Whether the cart is at or past ``target_x`` (on the side its sign names): (..., 4) -> (...,) bool.

    The one definition of the travel goal: :class:`TravelTask` and the planner's travel task
    (:mod:`sb3_hlsl.planning`) both call it, so planning and scoring cannot disagree.
    """
    x = np.asarray(obs)[..., 0]
    return x >= target_x if target_x > 0 else x <= target_x


def hold_reward(
    obs: np.ndarray, target_x: float, width: float, band: float, upright: float, sparse: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Position-hold reward and in-band flag of steps that did not end in a fall: (..., 4) -> two (...,).

    Shaped: ``exp(-0.5 ((x - x*) / width)^2)`` while ``|theta| <= upright``; sparse: 1 inside the
    band (``|x - x*| <= band``, upright), else 0. The one definition, shared by
    :class:`PositionHoldTask` and the planner's hold task.
    """
    o = np.asarray(obs, dtype=np.float64)
    offset = o[..., 0] - target_x
    up = np.abs(o[..., 2]) <= upright
    in_band = up & (np.abs(offset) <= band)
    reward = in_band.astype(np.float64) if sparse else np.where(up, np.exp(-0.5 * (offset / width) ** 2), 0.0)
    return reward, in_band


class TravelTask(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Sparse travel: +1 and success on reaching ``x >= target_x`` with the pole up; 0 otherwise.

    Why sparse: it is the case skills are for. A flat agent must discover a sustained ~0.5 m/s
    balanced run by chance before it sees any reward; a level-3 skill that moves the cart far is one
    action away from the goal. The success step terminates the episode (a goal, not a race), so the
    discounted return also rewards getting there sooner.

    :param env: a CartPole-mod env (possibly wrapped).
    :param target_x: goal position in metres (10); a negative one is a goal to the left (x <= target_x).
    """

    #: the reward comes only at the goal (``env.get_wrapper_attr("sparse")``; recommended_skill_steps reads it)
    sparse = True

    def __init__(self, env: gym.Env, target_x: float = 10.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, target_x=target_x)
        gym.Wrapper.__init__(self, env)
        _check_cartpole_obs(env, "TravelTask")
        self.target_x = _check_finite("target_x", target_x)
        if self.target_x == 0.0:
            raise ValueError("target_x must be non-zero (the cart starts at 0): +10.0 goes right, -10.0 left")

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, {**info, "is_success": False}

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        # the pole falling on the same step is a failure, even past the line
        success = bool(travel_reached(obs, self.target_x)) and not terminated
        return obs, float(success), bool(terminated or success), bool(truncated), {**info, "is_success": success}


def _check_finite(name: str, value: float) -> float:
    if not (isinstance(value, int | float | np.integer | np.floating) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


class _InBandTask(gym.Wrapper):
    """What the shaped tasks share: a per-step reward and an in-band count that makes the episode a success.

    ``info["is_success"]`` turns True once ``success_steps`` steps of the episode were in the band
    (not necessarily consecutive) and stays True. The step the pole falls on earns nothing and does
    not count. Subclasses say, in :meth:`_score`, what one balanced step earns and whether it is in
    the band.
    """

    #: a reward on every balanced step (PositionHoldTask(sparse=True) sets its own)
    sparse = False

    def __init__(self, env: gym.Env, task: str, success_steps: int) -> None:
        gym.Wrapper.__init__(self, env)
        _check_cartpole_obs(env, task)
        if not isinstance(success_steps, int | np.integer) or success_steps < 1:
            raise ValueError(f"success_steps must be a positive integer, got {success_steps!r}")
        self.success_steps = int(success_steps)
        self.steps_in_band = 0

    def _score(self, obs: np.ndarray) -> tuple[float, bool]:
        """(reward, in the band) of a step that did not end in a fall."""
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.steps_in_band = 0
        return obs, {**info, "is_success": False, "steps_in_band": 0}

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        reward, in_band = (0.0, False) if terminated else self._score(obs)
        self.steps_in_band += int(in_band)
        info = {**info, "is_success": self.steps_in_band >= self.success_steps, "steps_in_band": self.steps_in_band}
        return obs, reward, bool(terminated), bool(truncated), info


class TargetSpeedTask(_InBandTask, gym.utils.RecordConstructorArgs):
    """Shaped speed tracking: reward ``exp(-0.5 ((x_dot - v*) / tol)^2)`` per balanced step.

    Why this shape: a Gaussian of the speed error is dense near the target (a gradient to follow)
    but nearly zero at rest, so "balance in place" earns nothing and cannot trap the agent; holding
    ``v*`` needs the pole leaned just enough to cancel drift, which is exactly the kind of
    behaviour HLSL's translation-invariant skills (they never see x) can encode.

    :param env: a CartPole-mod env (possibly wrapped).
    :param target_speed: v*, m/s (+1.0: rightwards).
    :param tolerance: tol, m/s: the Gaussian's width and the success band (0.25).
    :param success_steps: in-band steps that make the episode a success (500 = 10 s).
    """

    def __init__(
        self, env: gym.Env, target_speed: float = 1.0, tolerance: float = 0.25, success_steps: int = 500
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, target_speed=target_speed, tolerance=tolerance, success_steps=success_steps
        )
        _InBandTask.__init__(self, env, "TargetSpeedTask", success_steps)
        self.target_speed = _check_finite("target_speed", target_speed)
        self.tolerance = _check_positive("tolerance", tolerance)

    def _score(self, obs: np.ndarray) -> tuple[float, bool]:
        error = (float(obs[1]) - self.target_speed) / self.tolerance
        return math.exp(-0.5 * error * error), abs(error) <= 1.0


class PositionHoldTask(_InBandTask, gym.utils.RecordConstructorArgs):
    """Shaped position hold: reward ``exp(-0.5 ((x - x*) / width)^2)`` per step with the pole upright.

    Why this task: it asks for the two things a downstream agent most needs from a skill vocabulary:
    move a set distance, then hold still.
    The Gaussian is wide enough (1 m) that the first metre towards the goal already pays, and an
    agent that only balances in place earns almost nothing; the upright gate (``|theta| <= 0.2``)
    means a wobbling drift across the goal scores less than holding there.

    :param env: a CartPole-mod env (possibly wrapped).
    :param target_x: x*, metres (3.0).
    :param width: the Gaussian's width, metres (1.0).
    :param band: success band around x*, metres (0.5).
    :param upright: the angle gate, radians (0.2).
    :param success_steps: in-band upright steps that make the episode a success (500 = 10 s).
    :param sparse: reward 1 per in-band upright step and 0 elsewhere, instead of the Gaussian.
    """

    def __init__(
        self,
        env: gym.Env,
        target_x: float = 3.0,
        width: float = 1.0,
        band: float = 0.5,
        upright: float = 0.2,
        success_steps: int = 500,
        sparse: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, target_x=target_x, width=width, band=band, upright=upright, success_steps=success_steps,
            sparse=sparse,
        )
        _InBandTask.__init__(self, env, "PositionHoldTask", success_steps)
        self.target_x = _check_finite("target_x", target_x)
        self.width = _check_positive("width", width)
        self.band = _check_positive("band", band)
        self.upright = _check_positive("upright", upright)
        self.sparse = bool(sparse)

    def _score(self, obs: np.ndarray) -> tuple[float, bool]:
        reward, in_band = hold_reward(obs, self.target_x, self.width, self.band, self.upright, self.sparse)
        return float(reward), bool(in_band)


def make_travel_env(target_x: float = 10.0, **cartpole_kwargs: Any) -> TravelTask:
    """Entry point of ``CartPole-mod-travel``: :class:`TravelTask` over a fresh :class:`CartPoleModEnv`.

    ``cartpole_kwargs`` (``render_mode``, thresholds, ...) go to the env; ``gym.make`` adds the
    1000-step ``TimeLimit`` outside.
    """
    return TravelTask(CartPoleModEnv(**cartpole_kwargs), target_x=target_x)


def make_speed_env(
    target_speed: float = 1.0, tolerance: float = 0.25, success_steps: int = 500, **cartpole_kwargs: Any
) -> TargetSpeedTask:
    """Entry point of ``CartPole-mod-speed``: :class:`TargetSpeedTask` over a fresh :class:`CartPoleModEnv`."""
    return TargetSpeedTask(
        CartPoleModEnv(**cartpole_kwargs), target_speed=target_speed, tolerance=tolerance, success_steps=success_steps
    )


def make_hold_env(
    target_x: float = 3.0,
    width: float = 1.0,
    band: float = 0.5,
    upright: float = 0.2,
    success_steps: int = 500,
    **cartpole_kwargs: Any,
) -> PositionHoldTask:
    """Entry point of ``CartPole-mod-hold``: :class:`PositionHoldTask` over a fresh :class:`CartPoleModEnv`."""
    return PositionHoldTask(
        CartPoleModEnv(**cartpole_kwargs), target_x=target_x, width=width, band=band, upright=upright,
        success_steps=success_steps,
    )


def make_sparse_hold_env(
    target_x: float = 3.0, band: float = 0.5, upright: float = 0.2, success_steps: int = 500, **cartpole_kwargs: Any
) -> PositionHoldTask:
    """Entry point of ``CartPole-mod-hold-sparse``: :class:`PositionHoldTask` with ``sparse=True``."""
    return PositionHoldTask(
        CartPoleModEnv(**cartpole_kwargs), target_x=target_x, band=band, upright=upright,
        success_steps=success_steps, sparse=True,
    )


# gym.make checks a creator's render modes through its ``metadata``
make_travel_env.metadata = CartPoleModEnv.metadata  # type: ignore[attr-defined]
make_speed_env.metadata = CartPoleModEnv.metadata  # type: ignore[attr-defined]
make_hold_env.metadata = CartPoleModEnv.metadata  # type: ignore[attr-defined]
make_sparse_hold_env.metadata = CartPoleModEnv.metadata  # type: ignore[attr-defined]

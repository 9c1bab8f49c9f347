"""What a skill planner optimises: a task's per-step reward, its goal, and a cost-to-go.

A planner scores each candidate (a skill code, or a primitive action sequence) by simulating it
for one decision interval from a copy of the current state:

    score = sum of the task's rewards over the interval + value(state where it ended)

The value (a cost-to-go, higher is better) is what makes a short-sighted search work: a greedy
choice over 7 or 49 steps cannot see that a lean which pays now drops the pole 100 steps later.
A candidate whose simulation ends in a fall gets no value and is ranked below every candidate that
stays up (among falls, the one that lasted longer ranks higher); a candidate that reaches the
task's goal (``goal``, which ends the episode) gets no value either, since nothing follows.

The tasks below are the CartPole-mod tasks of :mod:`sb3_hlsl.envs.tasks` with the SAME reward
code (:func:`~sb3_hlsl.envs.tasks.hold_reward`, :func:`~sb3_hlsl.envs.tasks.travel_reached`), so
what the planner optimises is what the env scores. Their value is the LQR cost-to-go of the
linearised cart-pole (:func:`~sb3_hlsl.envs.controllers.cartpole_lqr`), ``-scale * e' P e`` with
the position error clipped to +-1 m: near the goal it ranks states by how much a good controller
would still lose; far from it, the clipped position term stays constant and the cross terms of
``P`` favour moving towards the goal at a moderate speed with the pole up, which is how
:class:`~sb3_hlsl.envs.controllers.LQRController` travels too.

Why 1 m and not the controller's 3 m (measured, docs/downstream.md): with a 3 m clip the
primitive planner scores more (894-909 on hold at 3 m, 717-737 at +-10 m, against 823-848 and
333-365), but the value then asks for speeds that a 7-step primitive action sequence can still
brake from and a skill often cannot: on the same model the level-1 planner went from 827 to 0
(the pole fell at step 39). A yardstick that breaks the skills it measures is no yardstick; 1 m
keeps both upright. The value's scale (0.05 to 2) moves the primitive planner's score by < 2%.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_hlsl.envs.controllers import cartpole_lqr
from sb3_hlsl.envs.tasks import HOLD_TASK_ID, SPARSE_HOLD_TASK_ID, TRAVEL_TASK_ID, hold_reward, travel_reached

__all__ = ["PlanningTask", "cartpole_cost_to_go", "hold_task", "travel_task"]

#: ``reward(next_obs (B, D), fell (B,)) -> (B,)``: the reward of one step, for B copies at once
RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: ``value(states (B, S)) -> (B,)``: the cost-to-go of where a decision ended (higher is better)
ValueFn = Callable[[np.ndarray], np.ndarray]
#: ``goal(next_obs (B, D)) -> (B,) bool``: reached the goal (the episode ends there, a success)
GoalFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PlanningTask:
    """A task in the form a planner can simulate, batched over copies of the env.

    :param reward: the per-step reward, vectorised over copies; called on the observation after
        each step and whether the pole fell on that step.
    :param env_id: the Gymnasium id whose episodes the planner is evaluated on (its ``reward``
        should be this function); its unwrapped env must have ``get_state`` / ``set_state``.
    :param env_kwargs: keyword arguments for ``gym.make(env_id, ...)``.
    :param value: the cost-to-go of a decision's end state (None: 0, a purely greedy search).
    :param goal: where reaching a state ends the episode (None: no goal).
    :param name: a short label for reports.
    """

    reward: RewardFn
    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    value: ValueFn | None = None
    goal: GoalFn | None = None
    name: str = "task"

    def __post_init__(self) -> None:
        if not callable(self.reward):
            raise TypeError(
                f"PlanningTask.reward must be callable as reward(next_obs (B, D), fell (B,)) -> (B,), "
                f"got {type(self.reward).__name__}"
            )
        for name in ("value", "goal"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise TypeError(f"PlanningTask.{name} must be callable or None, got {type(fn).__name__}")
        if not isinstance(self.env_id, str) or not self.env_id:
            raise TypeError(f"PlanningTask.env_id must be a Gymnasium id, got {self.env_id!r}")


def cartpole_cost_to_go(target_x: float, scale: float, max_position_error: float = 1.0) -> ValueFn:
    """``value(states) = -scale * e' P e`` with ``e = s - (target_x, 0, 0, 0)``, ``e_x`` clipped to +-max."""
    if not max_position_error > 0 or not scale > 0:
        raise ValueError(f"scale and max_position_error must be > 0, got {scale!r}, {max_position_error!r}")
    _, p = cartpole_lqr()

    def value(states: np.ndarray) -> np.ndarray:
        e = np.array(states, dtype=np.float64, copy=True)  # (B, 4)
        e[:, 0] = np.clip(e[:, 0] - target_x, -max_position_error, max_position_error)
        return -scale * np.einsum("bi,ij,bj->b", e, p, e)

    return value


def hold_task(
    target_x: float = 3.0,
    width: float = 1.0,
    band: float = 0.5,
    upright: float = 0.2,
    sparse: bool = False,
    max_position_error: float = 1.0,
) -> PlanningTask:
    """``CartPole-mod-hold`` (or ``-hold-sparse``) at ``target_x``, with the LQR cost-to-go.

    The value's scale, ``0.5 / width^2``, turns the LQR's position cost (1 per m^2 and step) into
    the reward the Gaussian loses to first order (``1 - exp(-0.5 d^2 / w^2) ~ 0.5 d^2 / w^2``), so
    the reward gathered and the value are in the same units.
    """

    def reward(obs: np.ndarray, fell: np.ndarray) -> np.ndarray:
        r, _ = hold_reward(obs, target_x, width, band, upright, sparse)
        return np.where(fell, 0.0, r)

    env_id = SPARSE_HOLD_TASK_ID if sparse else HOLD_TASK_ID
    kwargs: dict[str, Any] = {"target_x": target_x, "band": band, "upright": upright}
    if not sparse:
        kwargs["width"] = width
    label = f"{'sparse ' if sparse else ''}hold at {target_x:g} m"
    return PlanningTask(reward, env_id, kwargs, cartpole_cost_to_go(target_x, 0.5 / width**2, max_position_error),
                        name=label)


def travel_task(target_x: float = 10.0, max_position_error: float = 1.0) -> PlanningTask:
    """Sparse ``CartPole-mod-travel`` to ``target_x`` (either sign), with the LQR cost-to-go towards it.

    The only reward is the goal's +1, so the value only orders the states short of it; its scale
    does not matter (any alive state has a value <= 0 < 1).
    """
    if target_x == 0:
        raise ValueError("target_x must be non-zero (the cart starts at 0)")

    def reward(obs: np.ndarray, fell: np.ndarray) -> np.ndarray:
        return (travel_reached(obs, target_x) & ~fell).astype(np.float64)

    def goal(obs: np.ndarray) -> np.ndarray:
        return travel_reached(obs, target_x)

    return PlanningTask(reward, TRAVEL_TASK_ID, {"target_x": target_x},
                        cartpole_cost_to_go(target_x, 0.5, max_position_error), goal, name=f"travel to {target_x:g} m")

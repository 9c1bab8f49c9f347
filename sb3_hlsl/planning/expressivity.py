"""Skill expressivity: what a level's skills can do on a task when chosen well, as a share of primitive actions.

An agent trained over :class:`~sb3_hlsl.wrappers.SkillWrapper` can only do as well as the skills
let it; how well it learns to use them is a second question. The planner separates the two: it
chooses each decision's skill by simulation (:class:`~sb3_hlsl.planning.SkillPlanner`), so its
return is what the level can express. The yardstick is the same planner over every primitive
action sequence of one primitive skill's length (2^7 for CartPole-mod), so

    expressivity(level, task) = planner return over the level's skills / planner return over primitives

is 1 when the skills lose nothing against the env's own actions (it can pass 1: a skill held for
49 steps sees further than a 7-step sequence).

Decision intervals (:func:`expressivity_steps`): level 1 every ``chunk_length`` (7) steps, every
higher level every ``chunk_length ** 2`` (49) steps, the period a level-3 skill holds a level-2
skill: the decisions a manager one level up would make.

Tasks (:data:`EXPRESSIVITY_TASKS`): position hold at 3 m (``CartPole-mod-hold``) and go to +-10 m
and hold there (the same task at +-10 m): a short precise move and a long trip in either
direction.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.planning.planner import SkillPlanner
from sb3_hlsl.planning.task import PlanningTask, hold_task

__all__ = [
    "DEFAULT_EXPRESSIVITY_TASKS",
    "EXPRESSIVITY_TASKS",
    "expressivity_steps",
    "has_planner_tasks",
    "require_planner_env",
    "skill_expressivity",
]

#: the tasks skill expressivity can be measured on, by name
EXPRESSIVITY_TASKS: dict[str, Callable[[], PlanningTask]] = {
    "hold": lambda: hold_task(3.0),
    "goto+10": lambda: hold_task(10.0),
    "goto-10": lambda: hold_task(-10.0),
}
#: what ``sb3-hlsl report`` measures
DEFAULT_EXPRESSIVITY_TASKS = ("hold", "goto+10", "goto-10")


def _planner_batch_class(env: Any) -> type:
    from sb3_hlsl.envs import probe_batch_env

    with probe_batch_env(env) as probe:
        return type(probe)


def has_planner_tasks(env: Any) -> bool:
    """Whether ``env`` (an env, id or factory) is CartPole-mod, the one env with planner tasks."""
    from sb3_hlsl.envs.cartpole_batch import BatchCartPoleMod

    return issubclass(_planner_batch_class(env), BatchCartPoleMod)


def require_planner_env(env: Any, who: str, error: type[ValueError] = ValueError) -> None:
    """Raise ``error`` unless ``env`` (an env, id or factory) is CartPole-mod, the one env with planner tasks.

    ``who`` names the caller in the message (an extension that measures with the planner).
    """
    from sb3_hlsl.envs.cartpole_batch import BatchCartPoleMod

    batch_class = _planner_batch_class(env)
    if not issubclass(batch_class, BatchCartPoleMod):
        raise error(
            f"{who} measures with the skill planner, whose tasks are CartPole-mod's; the env "
            f"batches as {batch_class.__name__}. Train without it on this env"
        )


def expressivity_steps(hierarchy: SkillHierarchy, level: int) -> int:
    """The decision interval of ``level`` in the expressivity measurement: 7 at level 1, 49 above."""
    hierarchy.config.check_level(level)
    chunk = hierarchy.config.chunk_length
    return chunk if level == 1 else chunk**2


def skill_expressivity(
    model: Any,
    levels: Iterable[int] | None = None,
    tasks: Iterable[str] = DEFAULT_EXPRESSIVITY_TASKS,
    n_episodes: int = 1,
    seed: int = 0,
    grid_points: int = 9,
    primitive_returns: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Planner returns per level and task, and their shares of the primitive planner's.

    :param model: an ``HLSL`` model or its ``hierarchy``.
    :param levels: the levels to measure (default: all).
    :param tasks: names in :data:`EXPRESSIVITY_TASKS`.
    :param n_episodes: episodes per planner (reset seeds ``seed .. seed + n - 1``; the planner and the
        skills are deterministic, so one episode per start state is the whole story).
    :param grid_points: skill grid points per latent dimension.
    :param primitive_returns: the primitive planner's mean returns by task name, from an earlier call
        with the same ``n_episodes`` and ``seed`` (``result["tasks"][name]["primitive_return"]``): the
        yardstick does not depend on the model, so a caller measuring often computes it once.
    :returns: ``{"tasks": {name: {"primitive_return", "levels": {L: {"return", "share", "steps",
        "success_rate"}}}}, "levels": {L: {name: share}}, "seconds", ...}`` (JSON-ready; shares are
        None where the primitive planner scores 0).
    """
    hierarchy = getattr(model, "hierarchy", model)
    if not isinstance(hierarchy, SkillHierarchy):
        raise TypeError(f"model must be an HLSL model or its hierarchy, got {type(model).__name__}")
    chosen_levels = list(range(1, hierarchy.n_levels + 1)) if levels is None else [int(x) for x in levels]
    for level in chosen_levels:
        hierarchy.config.check_level(level)
    names = list(tasks)
    unknown = [t for t in names if t not in EXPRESSIVITY_TASKS]
    if unknown:
        raise ValueError(f"unknown expressivity task(s) {unknown}: use {', '.join(EXPRESSIVITY_TASKS)}")
    result: dict[str, Any] = {"grid_points": grid_points, "n_episodes": n_episodes, "seed": seed, "tasks": {},
                              "levels": {str(level): {} for level in chosen_levels}}
    seconds = 0.0
    for name in names:
        task = EXPRESSIVITY_TASKS[name]()
        if primitive_returns is not None and name in primitive_returns:
            base_return = float(primitive_returns[name])
        else:
            primitive = SkillPlanner.primitive(task, steps=hierarchy.config.chunk_length)
            base = primitive.evaluate(n_episodes, seed)
            primitive.close()
            seconds += base.seconds
            base_return = base.mean_return
        entry: dict[str, Any] = {"primitive_return": base_return, "levels": {}}
        for level in chosen_levels:
            steps = expressivity_steps(hierarchy, level)
            planner = SkillPlanner.for_level(hierarchy, level, task, steps=steps, grid_points=grid_points)
            run = planner.evaluate(n_episodes, seed)
            planner.close()
            seconds += run.seconds
            share = run.mean_return / base_return if base_return > 0 else None
            entry["levels"][str(level)] = {"return": run.mean_return, "share": share, "steps": steps,
                                           "success_rate": run.success_rate,
                                           "mean_length": float(np.mean(run.lengths))}
            result["levels"][str(level)][name] = share
        result["tasks"][name] = entry
    result["seconds"] = round(seconds, 2)
    return result

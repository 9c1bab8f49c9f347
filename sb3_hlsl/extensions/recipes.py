"""The extensions a model trains with when none are named: a measured recipe where one exists.

The paper's algorithm leaves the upper levels to a seed lottery on CartPole-mod: on seeds 0-4 of
the default schedule, level 2 holds the cart (>= 85% of the primitive planner) on 2 seeds and
level 3 survives from reset (>= 95%) on none (issue 23, docs/upper-levels.md). Two extensions
together end most of it there: the composition guard on both measures (a primitive retraining
that breaks level 2's success or an upper level's hold is undone) and the best phase with
survival (the run ends with the phase whose upper levels the planner scores best, times the top
level's survival). On seeds 0-4 they win on 4 of 5 seeds and raise level-3 survival on all 5
(0/91/39/88/75% -> 73/99/99/97/100%), for +11% training time. By issue 23's rule that makes them
CartPole-mod's default.

Both measure with the skill planner, whose tasks only CartPole-mod has, and both were measured on
the default schedule, so the recipe applies exactly there: an env the planner covers, the named
"default" schedule (any of its knobs) and at least 2 levels. Everywhere else, and with
``extensions=None`` (``sb3-hlsl train --reference``), the model trains the paper's algorithm.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sb3_hlsl.extensions.base import Extension, extensions_from_config

__all__ = ["CARTPOLE_MOD_RECIPE", "RECOMMENDED", "recipe_applies", "recommended_extensions", "wants_recipe"]

#: the ``extensions`` value that asks for the env's recipe (HLSL's default)
RECOMMENDED = "recommended"

#: CartPole-mod's recipe on the default schedule, as config dicts (the other fields at their defaults)
CARTPOLE_MOD_RECIPE: tuple[Mapping[str, Any], ...] = (
    {"name": "composition_guard", "measure": "both"},
    {"name": "best_phase", "survival": True},
)


def recipe_applies(env: Any, n_levels: int = 3, schedule: Any = "default") -> bool:
    """Whether ``env`` (an env, id or factory) with ``n_levels`` and ``schedule`` gets the recipe."""
    from sb3_hlsl.planning.expressivity import has_planner_tasks
    from sb3_hlsl.training.schedule import as_schedule_config

    if env is None or n_levels < 2:
        return False
    config = as_schedule_config(schedule)  # None for a list of phases
    return config is not None and config.name == "default" and has_planner_tasks(env)


def recommended_extensions(env: Any, n_levels: int = 3, schedule: Any = "default") -> list[Extension]:
    """The extensions ``env`` trains with by default: CartPole-mod's recipe where it applies, else none.

    ``HLSL(env)`` uses them; ``HLSL(env, extensions=None)`` (or ``[]``) trains the paper's algorithm.
    To add an extension to the recipe: ``extensions=[*recommended_extensions(env), FreeBits(1.0)]``.
    """
    return extensions_from_config(CARTPOLE_MOD_RECIPE) if recipe_applies(env, n_levels, schedule) else []


def wants_recipe(extensions: object) -> bool:
    """Whether HLSL's ``extensions`` asks for the env's recipe; any other string is an error naming the choices."""
    if not isinstance(extensions, str):
        return False
    if extensions != RECOMMENDED:
        raise ValueError(
            f"extensions takes {RECOMMENDED!r} (the env's recipe, the default), None (the paper's algorithm) "
            f"or a list of extensions, got {extensions!r}"
        )
    return True

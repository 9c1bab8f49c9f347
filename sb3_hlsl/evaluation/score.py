"""One number per trained model, for picking the best of several seeds.

HLSL's outcome varies a lot with the seed (docs/benchmarks.md), so a sweep trains several and
keeps the best. The score is computed from a report's ``metrics.json`` (the same numbers
``sb3-hlsl report`` prints), so any saved model can be scored after the fact:

    score = survival * ln(1 + spread) * repertoire * expressivity

- ``survival``: the lowest success rate over the levels (share of grid skills that keep the pole
  up for their level's whole horizon). A hierarchy is only as usable as its weakest level: a level
  that falls makes every level above it fall too.
- ``spread``: the top level's travel std (cart displacement across grid skills, in the env's
  position units; metres for CartPole-mod). Skills that all do the same thing are worth little
  however well they survive. The logarithm keeps a model with very long travels from outranking
  one that survives better: going from 5 m to 10 m of spread is worth as much as from 10 m to 20 m.

- ``repertoire``: the mean over levels >= 2 (level 1 in a one-level model) of N_eff / 16, the share
  of the 16 probe skills that behave distinguishably from 40 start states each
  (:mod:`~sb3_hlsl.evaluation.repertoire`). Survival and spread are measured from one reset state;
  this term asks whether the skills are different behaviours, not one behaviour plus noise, and
  whether both latent dimensions matter (a dead dimension caps it at 4 of 16).

- ``expressivity``: the mean over levels >= 2 (level 1 in a one-level model) of the level's skill
  expressivity (:mod:`~sb3_hlsl.planning.expressivity`) averaged over its tasks, each share
  clipped to [0, 1]: can a planner that picks the level's skills well do the downstream tasks
  (hold at 3 m, go to +-10 m) as well as one over primitive actions? The other terms describe the
  skills; this one asks whether they are usable, so ``best/`` is the seed an agent can use.

Envs without a declared position (no travel metrics) drop the spread term; reports written
without the repertoire (``write_report(..., repertoire=False)``, older metrics.json) drop the
repertoire term; reports without expressivity (envs other than CartPole-mod, older
metrics.json) drop the expressivity term.

Any other per-level number can rank a sweep instead: ``level_<L>.<key>`` with a key of
``metrics.json`` (higher is better), e.g. ``level_3.travel_range``.
"""

from __future__ import annotations

import difflib
import math
from typing import Any

__all__ = ["DEFAULT_SELECT", "SCORE_FORMULA", "SELECTABLE_KEYS", "check_select", "metric_value", "selection_score"]

#: the score in one line, for reports and leaderboards
SCORE_FORMULA = ("lowest success rate over the levels x ln(1 + top-level travel std) x mean N_eff/16 of the levels "
                 ">= 2 x their mean skill expressivity (docs/scaling-out.md)")

#: the name of the default selection score
DEFAULT_SELECT = "score"
#: per-level keys a sweep can be ranked by (all: higher is better)
SELECTABLE_KEYS = ("success_rate", "median_length", "mean_length", "travel_range", "travel_std")


def selection_score(metrics: dict[str, Any]) -> float:
    """``survival * ln(1 + spread)`` of a report's metrics (see the module docstring); survival alone without travel."""
    n_levels = int(metrics["n_levels"])
    levels = [metrics[f"level_{level}"] for level in range(1, n_levels + 1)]
    survival = min(float(entry["success_rate"]) for entry in levels)
    spread = levels[-1].get("travel_std")
    score = survival if spread is None else survival * math.log1p(max(float(spread), 0.0))
    upper = levels[1:] or levels
    repertoires = [entry.get("repertoire") for entry in upper]
    if all(repertoires):
        shares = [float(r["n_eff"]) / float(r["n_skills_probed"]) for r in repertoires]  # type: ignore[index]
        score *= sum(shares) / len(shares)
    expressivities = [entry.get("expressivity") for entry in upper]
    if all(expressivities):
        per_level = []
        for shares_by_task in expressivities:
            values = [min(max(float(v), 0.0), 1.0) for v in shares_by_task.values() if v is not None]  # type: ignore[union-attr]
            per_level.append(sum(values) / len(values) if values else 0.0)
        score *= sum(per_level) / len(per_level)
    return score


def check_select(select: str, n_levels: int | None = None) -> str:
    """``select`` if it names a score (``score`` or ``level_<L>.<key>``), else a ValueError that names the choices."""
    if select == DEFAULT_SELECT:
        return select
    level_text, _, key = select.partition(".")
    names = [DEFAULT_SELECT, *(f"level_{L}.{k}" for L in range(1, (n_levels or 3) + 1) for k in SELECTABLE_KEYS)]
    valid = level_text.startswith("level_") and level_text[6:].isdigit() and key in SELECTABLE_KEYS
    if valid and n_levels is not None and not 1 <= int(level_text[6:]) <= n_levels:
        raise ValueError(f"cannot select by {select!r}: the models have levels 1 to {n_levels}")
    if not valid:
        close = difflib.get_close_matches(select, names, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ValueError(
            f"cannot select by {select!r}: {hint}use 'score' or level_<L>.<key> with a key of "
            f"{', '.join(SELECTABLE_KEYS)}"
        )
    return select


def metric_value(metrics: dict[str, Any], select: str = DEFAULT_SELECT) -> float | None:
    """The value ``select`` ranks by (higher is better); None where the metrics lack it."""
    if select == DEFAULT_SELECT:
        return selection_score(metrics)
    level_text, _, key = select.partition(".")
    value = metrics.get(level_text, {}).get(key)
    return None if value is None else float(value)

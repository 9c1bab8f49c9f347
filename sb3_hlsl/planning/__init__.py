"""Skill planning: choose skills by simulating them, to measure what a level can do and to act zero-shot.

- :class:`SkillPlanner`: greedy search over a grid of skill codes (or primitive action sequences),
  scored by a :class:`PlanningTask`'s reward and cost-to-go on copies of the env's state.
- :func:`skill_expressivity`: the planner's return at each level as a share of the same planner
  over primitive actions, the number ``sb3-hlsl report`` and the multi-seed score use.
"""

from sb3_hlsl.planning.candidates import PrimitiveCandidates, SkillCandidates
from sb3_hlsl.planning.expressivity import (
    EXPRESSIVITY_TASKS,
    expressivity_steps,
    skill_expressivity,
)
from sb3_hlsl.planning.planner import FALL_SCORE, PlannerEvaluation, SkillPlanner
from sb3_hlsl.planning.task import PlanningTask, cartpole_cost_to_go, hold_task, travel_task

__all__ = [
    "EXPRESSIVITY_TASKS",
    "FALL_SCORE",
    "PlannerEvaluation",
    "PlanningTask",
    "PrimitiveCandidates",
    "SkillCandidates",
    "SkillPlanner",
    "cartpole_cost_to_go",
    "expressivity_steps",
    "hold_task",
    "skill_expressivity",
    "travel_task",
]

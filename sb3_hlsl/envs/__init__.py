"""Environments: CartPole-mod (single and batched), the ``BatchEnv`` interface and its Gymnasium adaptor.

Continuous control: :class:`BatchPendulum` and :class:`BatchMountainCarContinuous` are NumPy twins of
Gymnasium's Pendulum-v1 and MountainCarContinuous-v0 (``make_batch_env`` picks them), and
:class:`GymBatchEnv` serves any other env with a finite 1-D ``Box`` action space.

Importing this module registers the Gymnasium ids (guarded, so re-imports do not warn):

- ``"CartPole-mod"``: the HLSL training env (45-degree angle limit, |x| <= 1000, 1000-step limit);
- ``"CartPole-mod-eval"``: the evaluation / video variant (docs/algorithm.md, section 0.2): 50 degrees,
  |x| <= 100, 2400-step limit, zoomed-out rendering for the wide track.

and the downstream tasks of :mod:`sb3_hlsl.envs.tasks` (``"CartPole-mod-travel"``,
``"CartPole-mod-speed"``, ``"CartPole-mod-hold"``, ``"CartPole-mod-hold-sparse"``).

and, for each of Gymnasium's v5 MuJoCo locomotion envs, a twin that observes the torso's planar
position (``"sb3_hlsl/Hopper-v5"``, ``"sb3_hlsl/Walker2d-v5"``, ``"sb3_hlsl/HalfCheetah-v5"``,
``"sb3_hlsl/Ant-v5"``, ``"sb3_hlsl/Swimmer-v5"``: the same env made with
``exclude_current_positions_from_observation=False``). HLSL's networks do not see that position
(:func:`~sb3_hlsl.envs.descriptor.mujoco_descriptor`), so the skills are those of the plain env;
the metrics (travel, coverage) need it, and a string id carries it through the CLI and reports.

``gym.make("sb3_hlsl:CartPole-mod")`` works in a fresh process: the ``module:`` prefix imports
``sb3_hlsl``, which imports this module.
"""

from __future__ import annotations

import math

import gymnasium as gym

from sb3_hlsl.envs.base import BatchEnv, BatchEnvFactory
from sb3_hlsl.envs.batch import GymBatchEnv, make_batch_env, probe_batch_env
from sb3_hlsl.envs.cartpole_mod import (
    BatchCartPoleMod,
    CartPoleModEnv,
    cartpole_step,
    cartpole_terminated,
    cartpole_update,
)
from sb3_hlsl.envs.continuous_batch import ContinuousBatchEnv
from sb3_hlsl.envs.descriptor import EnvDescriptor, env_descriptor
from sb3_hlsl.envs.mountain_car_batch import BatchMountainCarContinuous
from sb3_hlsl.envs.pendulum_batch import BatchPendulum

__all__ = [
    "CARTPOLE_MOD_EVAL_ID",
    "CARTPOLE_MOD_EVAL_KWARGS",
    "CARTPOLE_MOD_ID",
    "BatchCartPoleMod",
    "BatchEnv",
    "BatchEnvFactory",
    "BatchMountainCarContinuous",
    "BatchPendulum",
    "CartPoleModEnv",
    "ContinuousBatchEnv",
    "EnvDescriptor",
    "GymBatchEnv",
    "cartpole_step",
    "cartpole_terminated",
    "cartpole_update",
    "env_descriptor",
    "make_batch_env",
    "probe_batch_env",
]

CARTPOLE_MOD_ID = "CartPole-mod"
CARTPOLE_MOD_EVAL_ID = "CartPole-mod-eval"

#: docs/algorithm.md, section 0.2: 50-degree angle limit, +-100 track; rendering shows 200 m of track
#: with the cart drawn at 24/100 size and the pole 10x longer, so the cart stays recognisable at that zoom.
CARTPOLE_MOD_EVAL_KWARGS = {
    "theta_threshold_radians": math.radians(50.0),
    "x_threshold": 100.0,
    "world_width": 200.0,
    "cart_scale": 0.24,
    "pole_scale": 10.0,
}

_ENTRY_POINT = "sb3_hlsl.envs.cartpole_mod:CartPoleModEnv"

if CARTPOLE_MOD_ID not in gym.registry:
    gym.register(id=CARTPOLE_MOD_ID, entry_point=_ENTRY_POINT, max_episode_steps=1000)

if CARTPOLE_MOD_EVAL_ID not in gym.registry:
    gym.register(
        id=CARTPOLE_MOD_EVAL_ID,
        entry_point=_ENTRY_POINT,
        max_episode_steps=2400,
        kwargs=dict(CARTPOLE_MOD_EVAL_KWARGS),
    )

# Downstream tasks (sb3_hlsl.envs.tasks): reward wrappers on CartPole-mod, same spaces and 1000-step episodes.
_TASK_ENTRY_POINTS = {
    "CartPole-mod-travel": "sb3_hlsl.envs.tasks:make_travel_env",
    "CartPole-mod-speed": "sb3_hlsl.envs.tasks:make_speed_env",
    "CartPole-mod-hold": "sb3_hlsl.envs.tasks:make_hold_env",
    "CartPole-mod-hold-sparse": "sb3_hlsl.envs.tasks:make_sparse_hold_env",
}
for _task_id, _task_entry_point in _TASK_ENTRY_POINTS.items():
    if _task_id not in gym.registry:
        gym.register(id=_task_id, entry_point=_task_entry_point, max_episode_steps=1000)

#: Gymnasium's v5 locomotion envs, by the module of their class
_MUJOCO_MODULES = {"Hopper": "hopper", "Walker2d": "walker2d", "HalfCheetah": "half_cheetah", "Ant": "ant",
                   "Swimmer": "swimmer"}
for _name, _module in _MUJOCO_MODULES.items():
    _id = f"sb3_hlsl/{_name}-v5"
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point=f"gymnasium.envs.mujoco.{_module}_v5:{_name}Env",
            max_episode_steps=1000,
            kwargs={"exclude_current_positions_from_observation": False},
        )

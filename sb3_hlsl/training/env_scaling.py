"""An env-scaled schedule: fewer skills per iteration for envs too slow for the default one.

The default schedule samples up to about 46 million env steps (Pendulum-v1 and
MountainCarContinuous-v0, whose episodes never end early: 46.4 M; CartPole-mod less, since its
skills fall). On a NumPy twin that is one or two minutes of stepping. On MuJoCo it is not: Hopper-v5
steps at about 8k steps/s inside training on this 2-core machine (envpool), so the default schedule
would spend some 95 minutes in the physics alone.

What scales the env steps without touching the schedule's phases, epochs or thresholds is the
number of skills an iteration samples: the latent grid (``grid_points_per_dim``, 20 x 20 = 400 in
the paper). Every sampler's env steps are proportional to it, and so is the training data. The
env-scaled grid is the largest one whose sampling fits a budget::

    f = min(1, speed * budget / (46.4e6 * top_horizon / 490))
    grid_points_per_dim = clip(floor(20 * sqrt(f)), 8, 20)

``speed`` is the env batch's measured steps/s (random actions, 256 copies), ``budget`` the
seconds of stepping allowed (30 minutes by default), ``top_horizon`` the top level's horizon (a
schedule's env steps are proportional to the horizons; 490 for the paper's 7 x 7 x 10). Fast envs
keep the paper's grid (f = 1); Hopper-v5 gets 12 x 12. The floor of 8 keeps the 4 x 4 percentile
probes and the selection meaningful. docs/envs.md gives the measured speeds and times.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.evaluation.coverage import uniform_random_actions

__all__ = [
    "DEFAULT_SAMPLING_BUDGET_S",
    "DEFAULT_SCHEDULE_ENV_STEPS",
    "env_scaled_grid_points",
    "env_scaled_kwargs",
    "measure_env_speed",
]

#: env steps of the default schedule on an env whose episodes never end early (Pendulum-v1, seed 0:
#: 46,414,335; benchmarks/results/continuous/train_pendulum_seed0_concurrent.log)
DEFAULT_SCHEDULE_ENV_STEPS = 46.4e6
#: the paper's top-level horizon: 7 x 7 x 10 steps
_REFERENCE_TOP_HORIZON = 490
_PAPER_GRID = 20
_MIN_GRID = 8
#: seconds of random-action env stepping the env-scaled schedule aims for (30 minutes; inside training
#: the policy's forward passes share the cores, so Hopper steps at ~8k/s where this probe measures ~10k)
DEFAULT_SAMPLING_BUDGET_S = 1800.0


def measure_env_speed(env: Any, n_copies: int = 256, seconds: float = 3.0, seed: int = 0) -> float:
    """Env steps per second of ``env``'s batch (``make_batch_env``) under uniformly random actions.

    Copies are reset when their episode ends, as in HLSL's samplers; the first reset is not timed.
    """
    if n_copies < 1 or not seconds > 0:
        raise ValueError(f"need n_copies >= 1 and seconds > 0, got {n_copies} and {seconds}")
    batch = make_batch_env(env, n_copies, seed=seed, time_limit=False)
    rng = np.random.default_rng(seed)
    space = batch.action_space
    try:
        batch.reset()
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            _, ended = batch.step(uniform_random_actions(space, n_copies, rng))
            steps += n_copies
            if ended.any():
                batch.reset(ended)
        return steps / (time.perf_counter() - start)
    finally:
        batch.close()


def env_scaled_grid_points(
    steps_per_second: float, budget_s: float = DEFAULT_SAMPLING_BUDGET_S, top_horizon: int = _REFERENCE_TOP_HORIZON
) -> int:
    """The latent grid per dimension whose schedule samples within ``budget_s`` (module docstring)."""
    if not steps_per_second > 0 or not budget_s > 0 or top_horizon < 1:
        raise ValueError(
            f"need steps_per_second > 0, budget_s > 0 and top_horizon >= 1, got {steps_per_second}, "
            f"{budget_s} and {top_horizon}"
        )
    needed = DEFAULT_SCHEDULE_ENV_STEPS * top_horizon / _REFERENCE_TOP_HORIZON
    f = min(1.0, steps_per_second * budget_s / needed)
    return int(min(_PAPER_GRID, max(_MIN_GRID, math.floor(_PAPER_GRID * math.sqrt(f)))))


def env_scaled_kwargs(
    env: Any, budget_minutes: float = DEFAULT_SAMPLING_BUDGET_S / 60, top_horizon: int = _REFERENCE_TOP_HORIZON
) -> dict[str, Any]:
    """``HLSL`` keywords of the env-scaled schedule for ``env``: ``{"grid_points_per_dim": g}``.

    Measures the env's speed (3 s) and sizes the grid so that sampling takes about
    ``budget_minutes``: ``HLSL("Hopper-v5", **env_scaled_kwargs("Hopper-v5"))``. Fast envs get the
    paper's 20; the CLI equivalent is ``--set grid_points_per_dim=g``.
    """
    speed = measure_env_speed(env)
    return {"grid_points_per_dim": env_scaled_grid_points(speed, budget_minutes * 60.0, top_horizon)}

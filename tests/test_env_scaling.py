"""The env-scaled schedule: the grid is the largest whose sampling fits the budget, the paper's for fast envs."""

from __future__ import annotations

import pytest

from sb3_hlsl.training.env_scaling import (
    DEFAULT_SCHEDULE_ENV_STEPS,
    env_scaled_grid_points,
    env_scaled_kwargs,
    measure_env_speed,
)


def test_fast_envs_keep_the_papers_grid_and_slow_ones_shrink_it_by_the_square_root():
    assert env_scaled_grid_points(1.3e6) == 20  # CartPole-mod's twin
    assert env_scaled_grid_points(10_163) == 12  # Hopper-v5 on envpool: f = 0.39, 20 * sqrt(f) = 12.5
    # exactly the default schedule's steps in the budget: the paper's grid; a quarter: half the grid
    full = DEFAULT_SCHEDULE_ENV_STEPS / 1800.0
    assert env_scaled_grid_points(full) == 20 and env_scaled_grid_points(full / 4) == 10
    assert env_scaled_grid_points(full / 4, budget_s=3600.0) == 14  # twice the budget: sqrt(1/2)
    assert env_scaled_grid_points(full / 2, top_horizon=245) == 20  # half the horizons: half the steps
    assert env_scaled_grid_points(1.0) == 8  # never below the floor


def test_bad_speeds_and_budgets_are_refused():
    with pytest.raises(ValueError, match="steps_per_second > 0"):
        env_scaled_grid_points(0.0)
    with pytest.raises(ValueError, match="budget_s > 0"):
        env_scaled_grid_points(1e4, budget_s=-1.0)
    with pytest.raises(ValueError, match="n_copies >= 1"):
        measure_env_speed("CartPole-mod", n_copies=0)


def test_the_measured_speed_of_a_numpy_twin_gives_the_papers_grid():
    assert measure_env_speed("CartPole-mod", n_copies=64, seconds=0.2) > 1e4
    assert env_scaled_kwargs("CartPole-mod") == {"grid_points_per_dim": 20}

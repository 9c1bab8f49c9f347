"""METRA's state coverage: cell counting, the random-action baseline, and a trained level's count."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tiny_model

from sb3_hlsl.envs import EnvDescriptor, env_descriptor
from sb3_hlsl.evaluation.coverage import cells_visited, random_action_cells, state_coverage


def test_cells_are_counted_once_each_in_one_and_two_dimensions() -> None:
    assert cells_visited(np.array([[0.1], [0.9], [1.0], [-0.1], [-0.9], [2.5]])) == 4  # [0,1) [1,2) [-1,0) [2,3)
    xy = np.array([[0.5, 0.5], [0.6, 0.4], [0.5, 1.5], [1.5, 0.5], [np.nan, 3.0]])
    assert cells_visited(xy) == 3  # the NaN row is skipped
    assert cells_visited(np.array([[0.1], [0.3], [0.6]]), cell=0.5) == 2
    assert cells_visited(np.zeros((0, 2))) == 0


def test_random_actions_get_exactly_the_steps_asked_for_and_stay_near_the_start() -> None:
    cells, steps = random_action_cells("CartPole-mod", 8, 100, dims=(0,), seed=0)
    assert steps == 104  # 13 steps on each of 8 copies: at least the 100 asked for
    assert 1 <= cells <= 2  # a random cart does not travel a metre in 13 steps


@pytest.fixture(scope="module")
def model():
    return tiny_model().learn()


def test_a_level_is_counted_beside_random_actions_over_the_same_steps(model) -> None:
    descriptor = env_descriptor("CartPole-mod")
    result = state_coverage(model.hierarchy, 3, "CartPole-mod", descriptor, n_trajectories=12, seed=0)
    assert result is not None and result.dims == (0,) and result.n_trajectories == 12
    assert 0 < result.env_steps <= 12 * model.hierarchy.horizon(3)
    assert result.random_env_steps >= result.env_steps and result.random_env_steps - result.env_steps < 12
    assert result.cells >= 1 and result.random_cells >= 1
    assert result.ratio == pytest.approx(result.cells / result.random_cells)
    again = state_coverage(model.hierarchy, 3, "CartPole-mod", descriptor, n_trajectories=12, seed=0)
    assert again == result  # seeded: the same codes, resets and random actions
    assert set(result.to_dict()) >= {"cells", "random_cells", "ratio", "env_steps", "dims"}


def test_an_env_without_a_position_has_no_coverage(model) -> None:
    generic = EnvDescriptor.generic(4)
    assert state_coverage(model.hierarchy, 1, "CartPole-mod", generic) is None
    with pytest.raises(ValueError, match="n_trajectories"):
        state_coverage(model.hierarchy, 1, "CartPole-mod", env_descriptor("CartPole-mod"), n_trajectories=0)

"""Downstream tasks: rewards, success and termination on hand-set states; registration and env checkers."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import sb3_hlsl  # noqa: F401  (registers the envs)
from sb3_hlsl.envs import CartPoleModEnv
from sb3_hlsl.envs.controllers import LQRController, cartpole_lqr_gain
from sb3_hlsl.envs.tasks import (
    HOLD_TASK_ID,
    SPARSE_HOLD_TASK_ID,
    SPEED_TASK_ID,
    TRAVEL_TASK_ID,
    PositionHoldTask,
    TargetSpeedTask,
    TravelTask,
)
from sb3_hlsl.envs.testing import ToyEnv6x3

TASK_IDS = [TRAVEL_TASK_ID, SPEED_TASK_ID, HOLD_TASK_ID]
#: pushing right (+10 N) changes x_dot by about +0.195 m/s in one 0.02 s step from rest, upright
RIGHT, LEFT = 1, 0


def placed(env_id: str, state: list[float], **kwargs) -> gym.Env:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.unwrapped.set_state(np.array(state, dtype=np.float64))
    return env


# ---------------------------------------------------------------------------------------------- registration
@pytest.mark.parametrize("env_id", TASK_IDS)
def test_registered_with_cartpole_mod_spaces(env_id: str) -> None:
    env = gym.make(env_id)
    base = gym.make("CartPole-mod")
    assert env.observation_space == base.observation_space  # so a CartPole-mod SkillWrapper accepts it
    assert env.action_space == base.action_space
    assert env.spec.max_episode_steps == 1000
    assert isinstance(env.unwrapped, CartPoleModEnv)
    assert isinstance(gym.make(f"sb3_hlsl:{env_id}"), gym.Env)  # the module: form (spawned workers)
    obs, info = env.reset(seed=0)
    assert info["is_success"] is False and np.all(np.abs(obs) <= 0.05)


def test_each_task_says_whether_its_reward_is_sparse() -> None:
    """recommended_skill_steps(..., sparse) and the examples read it through the wrappers."""
    sparse = {env_id: gym.make(env_id).get_wrapper_attr("sparse") for env_id in [*TASK_IDS, SPARSE_HOLD_TASK_ID]}
    assert sparse == {TRAVEL_TASK_ID: True, SPEED_TASK_ID: False, HOLD_TASK_ID: False, SPARSE_HOLD_TASK_ID: True}
    # and the sparse hold task's reward is what its flag says: 1 in the band, 0 just outside it
    inside, outside = placed(SPARSE_HOLD_TASK_ID, [3.0, 0, 0, 0]), placed(SPARSE_HOLD_TASK_ID, [5.0, 0, 0, 0])
    assert inside.step(RIGHT)[1] == 1.0 and outside.step(RIGHT)[1] == 0.0


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_env_checkers(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*Box observation space m.* is .*infinity.*")
        gym_check_env(gym.make(env_id), skip_render_check=True)
    sb3_check_env(gym.make(env_id), warn=True)


# ---------------------------------------------------------------------------------------------- travel
def test_travel_success_on_crossing_the_line() -> None:
    env = placed(TRAVEL_TASK_ID, [9.99, 1.0, 0.0, 0.0])
    obs, reward, terminated, truncated, info = env.step(RIGHT)
    assert obs[0] >= 10.0
    assert (reward, terminated, truncated, info["is_success"]) == (1.0, True, False, True)


def test_travel_no_reward_before_the_line() -> None:
    env = placed(TRAVEL_TASK_ID, [5.0, 1.0, 0.0, 0.0])
    for _ in range(3):
        _, reward, terminated, truncated, info = env.step(RIGHT)
        assert (reward, terminated, truncated, info["is_success"]) == (0.0, False, False, False)
    # the line is only on the right: far left is no success either
    env = placed(TRAVEL_TASK_ID, [-50.0, -1.0, 0.0, 0.0])
    assert env.step(LEFT)[1] == 0.0


def test_travel_falling_at_the_line_is_a_failure() -> None:
    env = placed(TRAVEL_TASK_ID, [9.999, 1.0, 0.785, 3.0])  # past the line next step, and the pole falls
    obs, reward, terminated, _, info = env.step(LEFT)
    assert obs[0] >= 10.0 and abs(obs[2]) > math.pi / 4
    assert (reward, terminated, info["is_success"]) == (0.0, True, False)


def test_travel_falling_and_time_limit() -> None:
    env = placed(TRAVEL_TASK_ID, [0.0, 0.0, 0.78, 3.0])
    _, reward, terminated, _, info = env.step(RIGHT)
    assert (reward, terminated, info["is_success"]) == (0.0, True, False)
    env = placed(TRAVEL_TASK_ID, [0.0, 0.0, 0.0, 0.0], max_episode_steps=4)
    for t in range(4):
        _, reward, terminated, truncated, info = env.step(t % 2)  # alternate: stays balanced near 0
        assert reward == 0.0 and not terminated and info["is_success"] is False
    assert truncated


def test_travel_target_parameter() -> None:
    env = TravelTask(CartPoleModEnv(), target_x=0.5)
    env.reset(seed=0)
    env.unwrapped.set_state(np.array([0.49, 1.0, 0.0, 0.0]))
    assert env.step(RIGHT)[1:3] == (1.0, True)


# ---------------------------------------------------------------------------------------------- speed
def test_speed_reward_is_a_gaussian_of_the_speed_error() -> None:
    env = placed(SPEED_TASK_ID, [0.0, 1.0, 0.0, 0.0])
    obs, reward, terminated, _, info = env.step(RIGHT)
    assert reward == pytest.approx(math.exp(-0.5 * ((float(obs[1]) - 1.0) / 0.25) ** 2))
    assert 0.6 < reward < 0.8 and not terminated  # x_dot ~ 1.195: 0.78 tolerance widths off
    assert info["steps_in_band"] == 1 and info["is_success"] is False
    at_rest = placed(SPEED_TASK_ID, [0.0, 0.0, 0.0, 0.0])
    assert at_rest.step(RIGHT)[1] < 1e-2  # standing still earns (almost) nothing
    backwards = placed(SPEED_TASK_ID, [0.0, -1.0, 0.0, 0.0])
    assert backwards.step(LEFT)[1] < 1e-12


def test_speed_no_reward_when_the_pole_falls() -> None:
    env = placed(SPEED_TASK_ID, [0.0, 1.0, 0.78, 3.0])
    _, reward, terminated, _, info = env.step(LEFT)
    assert (reward, terminated, info["steps_in_band"]) == (0.0, True, 0)


def test_speed_success_after_enough_steps_in_band() -> None:
    env = TargetSpeedTask(CartPoleModEnv(), success_steps=3)
    env.reset(seed=0)
    flags = []
    for _ in range(4):
        env.unwrapped.set_state(np.array([0.0, 0.95, 0.0, 0.0]))
        flags.append(env.step(RIGHT)[4]["is_success"])  # x_dot ~ 1.15: in the band
    assert flags == [False, False, True, True]
    env.unwrapped.set_state(np.array([0.0, 3.0, 0.0, 0.0]))
    assert env.step(RIGHT)[4]["is_success"] is True  # out of band now: success stays
    env.reset(seed=1)
    env.unwrapped.set_state(np.array([0.0, 3.0, 0.0, 0.0]))
    _, _, _, _, info = env.step(RIGHT)
    assert info["is_success"] is False and info["steps_in_band"] == 0  # reset clears the count


def test_success_rate_through_monitor_and_evaluate_policy() -> None:
    """SB3 reads info["is_success"] at the episode's last step, whichever wrapper ended it."""
    env = Monitor(gym.make(TRAVEL_TASK_ID, max_episode_steps=3))
    successes: list[bool] = []

    def callback(locals_: dict, _globals: dict) -> None:
        if locals_["done"]:
            successes.append(locals_["info"].get("is_success"))

    class Push:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.array([(i % 2) for i in range(len(obs))]), None

    evaluate_policy(Push(), env, n_eval_episodes=2, callback=callback)  # type: ignore[arg-type]
    assert successes == [False, False]


# ---------------------------------------------------------------------------------------------- position hold
def test_hold_reward_is_a_gaussian_of_the_distance_with_the_pole_upright() -> None:
    for x, expected in ((3.0, 1.0), (2.0, math.exp(-0.5)), (0.0, math.exp(-4.5))):
        env = placed(HOLD_TASK_ID, [x, 0.0, 0.0, 0.0])
        obs, reward, terminated, _, _ = env.step(RIGHT)
        assert not terminated
        assert reward == pytest.approx(math.exp(-0.5 * (obs[0] - 3.0) ** 2))
        assert reward == pytest.approx(expected, rel=1e-2)
    leaning = placed(HOLD_TASK_ID, [3.0, 0.0, 0.3, 0.0])  # at the goal, but past the 0.2 rad gate
    assert leaning.step(RIGHT)[1] == 0.0
    falling = placed(HOLD_TASK_ID, [3.0, 0.0, 0.785, 1.0])
    _, reward, terminated, _, _ = falling.step(LEFT)
    assert terminated and reward == 0.0


def test_hold_success_after_enough_upright_steps_in_the_band() -> None:
    env = PositionHoldTask(CartPoleModEnv(), success_steps=3)
    env.reset(seed=0)
    flags = []
    for x in (3.4, 2.6, 4.0, 3.0, 3.0):  # 4.0 is outside the 0.5 m band: it does not count
        env.unwrapped.set_state(np.array([x, 0.0, 0.0, 0.0]))
        flags.append(env.step(RIGHT)[4]["is_success"])
    assert flags == [False, False, False, True, True]
    env.reset(seed=1)
    assert env.step(RIGHT)[4]["steps_in_band"] == 0  # reset clears the count


def test_lqr_controller_holds_the_goal_and_balancing_alone_scores_little() -> None:
    """The hand-written ceiling: it reaches x* = 3 and stays; balancing at 0 earns ~0.011 per step."""
    gain = cartpole_lqr_gain()
    assert gain.shape == (4,) and gain[2] < 0 and gain[3] < 0  # u = -K s pushes towards the pole's lean
    returns = {}
    for target in (3.0, 0.0):
        env = Monitor(gym.make(HOLD_TASK_ID))
        mean, _ = evaluate_policy(LQRController(target), env, n_eval_episodes=2)  # type: ignore[arg-type]
        returns[target] = mean
    assert returns[3.0] > 850.0
    assert 5.0 < returns[0.0] < 20.0
    actions, state = LQRController(3.0).predict(np.zeros((5, 4)))
    assert actions.shape == (5,) and state is None
    with pytest.raises(ValueError, match="max_position_error"):
        LQRController(1.0, max_position_error=0.0)


# ---------------------------------------------------------------------------------------------- errors
def test_bad_parameters() -> None:
    with pytest.raises(ValueError, match="target_x must be non-zero"):
        TravelTask(CartPoleModEnv(), target_x=0.0)
    with pytest.raises(ValueError, match="tolerance must be a finite positive number"):
        TargetSpeedTask(CartPoleModEnv(), tolerance=0.0)
    with pytest.raises(ValueError, match="target_speed must be a finite number"):
        TargetSpeedTask(CartPoleModEnv(), target_speed=float("nan"))
    with pytest.raises(ValueError, match="success_steps must be a positive integer"):
        TargetSpeedTask(CartPoleModEnv(), success_steps=0)
    with pytest.raises(ValueError, match="needs a CartPole-mod observation"):
        TravelTask(ToyEnv6x3())
    with pytest.raises(ValueError, match="width must be a finite positive number"):
        PositionHoldTask(CartPoleModEnv(), width=0.0)
    with pytest.raises(ValueError, match="target_x must be a finite number"):
        PositionHoldTask(CartPoleModEnv(), target_x=float("inf"))

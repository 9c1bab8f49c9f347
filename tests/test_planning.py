"""The skill planner: known best choices, simulation equal to execution, predict as an agent, errors."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import tiny_model
from stable_baselines3.common.monitor import Monitor
from test_wrappers import steer

from sb3_hlsl.envs.cartpole_mod import cartpole_step, cartpole_terminated
from sb3_hlsl.envs.tasks import hold_reward
from sb3_hlsl.evaluation.downstream import evaluate_task
from sb3_hlsl.evaluation.score import selection_score
from sb3_hlsl.model import HierarchyConfig, SkillHierarchy
from sb3_hlsl.planning import (
    FALL_SCORE,
    PlanningTask,
    PrimitiveCandidates,
    SkillCandidates,
    SkillPlanner,
    hold_task,
    skill_expressivity,
    travel_task,
)
from sb3_hlsl.wrappers import ObservationBound

UPRIGHT = np.zeros(4)


def push_sign_hierarchy() -> SkillHierarchy:
    """Level 1 pushes right where z0 > 0 and left where z0 <= 0, whatever the state (logits (0, z0))."""
    hierarchy = SkillHierarchy(4, 2, (1, 2, 3), HierarchyConfig())
    decoder = hierarchy.levels[0].decoder
    linears = [m for m in decoder.trunk if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for p in decoder.parameters():
            p.zero_()
        z0 = 3  # input order: the 3 kept observation dims, then z
        linears[0].weight[0, z0], linears[0].weight[1, z0] = 1.0, -1.0
        for lin in linears[1:]:
            lin.weight[0, 0], lin.weight[1, 1] = 1.0, 1.0
        decoder.head.weight[1, 0], decoder.head.weight[1, 1] = 1.0, -1.0
    return hierarchy


def speed_task(sign: float) -> PlanningTask:
    """Reward ``sign * x_dot`` per step on CartPole-mod: the best skill pushes the cart that way all along."""
    return PlanningTask(lambda obs, fell: sign * obs[:, 1].astype(np.float64), "CartPole-mod", name="speed")


def simulated_return(state: np.ndarray, actions: list[int], sign: float) -> float:
    s = state.reshape(1, 4).astype(np.float64)
    total = 0.0
    for a in actions:
        s = cartpole_step(s, np.array([a]))
        total += sign * float(s[0, 1].astype(np.float32))
    return total


# ---------------------------------------------------------------------------------------------- the search
def test_known_best_skill_code() -> None:
    codes = np.array([[-1.0, 0.0], [1.0, 0.0], [-2.0, 0.5]], dtype=np.float32)
    candidates = SkillCandidates(push_sign_hierarchy(), 1, steps=7, codes=codes)
    right = SkillPlanner(candidates, speed_task(+1.0))
    scores = right.scores(UPRIGHT)
    assert right.plan(UPRIGHT).tolist() == [1]  # the only code that pushes right
    assert scores[0, 1] == pytest.approx(simulated_return(UPRIGHT, [1] * 7, +1.0), rel=1e-6)
    assert scores[0, 0] == pytest.approx(simulated_return(UPRIGHT, [0] * 7, +1.0), rel=1e-6)
    assert scores[0, 0] == pytest.approx(scores[0, 2])  # both push left: the same trajectory
    left = SkillPlanner(candidates, speed_task(-1.0))
    assert left.plan(UPRIGHT).tolist() == [0]  # ties go to the lowest index
    # several states at once: one plan each
    assert right.plan(np.stack([UPRIGHT, UPRIGHT + 0.01])).tolist() == [1, 1]


def test_known_best_primitive_sequence() -> None:
    planner = SkillPlanner(PrimitiveCandidates(2, 3), speed_task(+1.0))
    best = int(planner.plan(UPRIGHT)[0])
    assert planner.candidates.describe(best).tolist() == [1, 1, 1]
    worst = int(planner.scores(UPRIGHT)[0].argmin())
    assert planner.candidates.describe(worst).tolist() == [0, 0, 0]
    assert PrimitiveCandidates(2, 7).size == 128


def test_a_fall_ranks_below_every_upright_outcome() -> None:
    # the pole leans far right: pushing left (which the reward prefers) drops it, pushing right saves it
    leaning = np.array([0.0, 0.0, 0.7, 0.5])
    codes = np.array([[-1.0, 0.0], [1.0, 0.0]], dtype=np.float32)
    planner = SkillPlanner(SkillCandidates(push_sign_hierarchy(), 1, steps=7, codes=codes), speed_task(-1.0))
    s = leaning.reshape(1, 4)
    fell_at = None
    for t in range(7):
        s = cartpole_step(s, np.array([0]))
        if cartpole_terminated(s, np.pi / 4, 1000.0)[0]:
            fell_at = t + 1
            break
    assert fell_at is not None, "the test state must make pushing left fall within 7 steps"
    scores = planner.scores(leaning)[0]
    assert scores[0] == FALL_SCORE + fell_at
    assert scores[1] > FALL_SCORE / 2
    assert planner.plan(leaning).tolist() == [1]


def test_two_decision_lookahead_escapes_a_greedy_trap() -> None:
    """One push left pays a little at once; two pushes right pay much more: only lookahead sees it."""

    def trap(obs: np.ndarray, fell: np.ndarray) -> np.ndarray:
        v = obs[:, 1]
        return np.where((v > -0.25) & (v < -0.15), 1.0, 0.0) + np.where(v > 0.35, 10.0, 0.0)

    task = PlanningTask(trap, "CartPole-mod", name="trap")
    greedy = SkillPlanner(PrimitiveCandidates(2, 1), task)
    deep = SkillPlanner(PrimitiveCandidates(2, 1), task, lookahead=2, beam=2)
    assert greedy.plan(UPRIGHT).tolist() == [0]
    assert deep.plan(UPRIGHT).tolist() == [1]
    assert deep.scores(UPRIGHT)[0].tolist() == [1.0, 10.0]
    with pytest.raises(ValueError, match="lookahead must be 1 or 2"):
        SkillPlanner(PrimitiveCandidates(2, 1), task, lookahead=3)


def test_travel_goal_counts_once_and_ends_the_candidate() -> None:
    task = travel_task(0.05)  # two candidates from a state already moving right fast
    state = np.array([0.0, 1.0, 0.0, 0.0])
    codes = np.array([[-1.0, 0.0], [1.0, 0.0]], dtype=np.float32)
    scores = SkillPlanner(SkillCandidates(push_sign_hierarchy(), 1, steps=7, codes=codes), task).scores(state)[0]
    assert scores[1] == 1.0  # reached: the goal's reward, no value after it
    assert scores[0] == 1.0  # pushing left at 1 m/s still crosses 5 cm


# ---------------------------------------------------------------------------------------------- execution
@pytest.fixture(scope="module")
def steered() -> Any:
    return steer(tiny_model())


@pytest.mark.parametrize("level", [1, 2, 3])
def test_simulated_decision_is_what_the_env_returns(steered, level: int) -> None:
    """With deterministic skills, the chosen candidate's simulated reward is the env's reward."""
    base = hold_task(0.5)
    greedy = PlanningTask(base.reward, base.env_id, base.env_kwargs, value=None, name="greedy hold")
    steps = 7 if level == 1 else 49
    planner = SkillPlanner.for_level(steered, level, greedy, steps=steps, grid_points=5)
    env = gym.make(greedy.env_id, **greedy.env_kwargs)
    env.reset(seed=3)
    best = float(planner.scores(env.unwrapped.get_state()).max())
    run = planner.evaluate(n_episodes=1, seed=3, max_steps=steps)
    assert run.lengths == [steps] and run.decisions == 1
    assert run.returns[0] == pytest.approx(best, abs=1e-9)
    assert best > 0


def test_interrupted_decision_is_scored_as_it_runs(steered) -> None:
    """With an interrupt, a candidate is simulated up to it, valued there, and executed and re-planned the same way."""
    base = hold_task(0.5)
    greedy = PlanningTask(base.reward, base.env_id, base.env_kwargs, value=None, name="greedy hold")
    bound = ObservationBound(1, 0.2)  # the cart's speed: every steered skill passes it within 49 steps
    plain = SkillPlanner.for_level(steered, 2, greedy, steps=49, grid_points=5)
    cut = SkillPlanner.for_level(steered, 2, greedy, steps=49, grid_points=5, interrupt=bound)
    env = gym.make(greedy.env_id, **greedy.env_kwargs)
    obs, _ = env.reset(seed=3)
    state = env.unwrapped.get_state()
    scores = cut.scores(state)
    pick = int(scores.argmax())
    # run the chosen skill by hand until the bound trips: its return is the simulated score
    runner = cut.candidates.start(np.array([pick]))
    total, k, terminated = 0.0, 0, False
    while k < 49 and not terminated:
        obs, reward, terminated, _, _ = env.step(int(runner.act(obs[None].astype(np.float32))[0]))
        total += float(reward)
        k += 1
        if bool(bound(obs)):
            break
    assert not terminated and 1 <= k < 49
    assert scores[0, pick] == pytest.approx(total, abs=1e-9)
    assert scores[0, pick] < plain.scores(state).max()  # cut short: less reward gathered than over 49 steps
    run = cut.evaluate(n_episodes=1, seed=3, max_steps=k)
    assert run.decisions == 1 and run.lengths == [k] and run.returns[0] == pytest.approx(total, abs=1e-9)
    assert cut.evaluate(n_episodes=1, seed=3, max_steps=k + 1).decisions == 2  # re-planned where it tripped
    # predict does the same: a new decision (steps into it back to 1) right after the trip
    obs, _ = env.reset(seed=3)
    agent_state = None
    for t in range(k + 1):
        action, agent_state = cut.predict(obs, agent_state)
        assert agent_state[1][0] == (t + 1 if t < k else 1)
        obs, *_ = env.step(int(action))
    with pytest.raises(ValueError, match="booleans, got shape"):
        SkillPlanner.for_level(steered, 1, greedy, grid_points=3, interrupt=lambda o: abs(o[1]) > 0.3).scores(state)


@pytest.mark.slow
def test_full_episode_and_predict_as_an_agent(steered) -> None:
    task = hold_task(0.5)
    planner = SkillPlanner.for_level(steered, 2, task, steps=49, grid_points=5)
    run = planner.evaluate(n_episodes=2, seed=0)
    assert len(run.returns) == 2 and all(1 <= n <= 1000 for n in run.lengths)
    assert run.decisions == sum(-(-n // 49) for n in run.lengths)
    # predict: one action per call, a new decision every 49 steps, actions those of the chosen skill
    env = gym.make(task.env_id, **task.env_kwargs)
    obs, _ = env.reset(seed=0)
    state = None
    replay = None
    for t in range(100):
        action, state = planner.predict(obs, state)
        assert state[1][0] == t % 49 + 1
        if t % 49 == 0:
            replay = planner.candidates.start(state[0])
        assert int(action) == int(replay.act(obs[None].astype(np.float32))[0])
        obs, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            break
    # SB3's evaluation loop runs it like any agent
    returns, successes = evaluate_task(planner, Monitor(gym.make(task.env_id, **task.env_kwargs)), 1, seed=0)
    assert len(returns) == 1 and returns[0] >= 0.0 and len(successes) == 1


@pytest.mark.slow
def test_expressivity_and_the_score(steered) -> None:
    result = skill_expressivity(steered, levels=[1, 2], tasks=["hold"], grid_points=3)
    entry = result["tasks"]["hold"]
    assert entry["primitive_return"] > 800  # the primitive planner holds at 3 m
    for level in ("1", "2"):
        cell = entry["levels"][level]
        assert cell["share"] == pytest.approx(cell["return"] / entry["primitive_return"])
        assert result["levels"][level]["hold"] == cell["share"]
    assert entry["levels"]["1"]["steps"] == 7 and entry["levels"]["2"]["steps"] == 49
    metrics = {"n_levels": 2, "level_1": {"success_rate": 1.0, "expressivity": {"hold": 0.9}},
               "level_2": {"success_rate": 1.0, "expressivity": {"hold": 0.5, "goto+10": 1.7}}}
    assert selection_score(metrics) == pytest.approx((0.5 + 1.0) / 2)  # level >= 2, shares clipped to 1
    without = {"n_levels": 2, "level_1": {"success_rate": 1.0}, "level_2": {"success_rate": 1.0}}
    assert selection_score(without) == 1.0


# ---------------------------------------------------------------------------------------------- errors
def test_bad_input_gives_one_clear_error(steered) -> None:
    with pytest.raises(ValueError, match="has no get_state\\(\\)/set_state\\(\\)"):
        SkillPlanner.primitive(PlanningTask(lambda o, f: o[:, 0], "CartPole-v1"))
    with pytest.raises(ValueError, match="level must be in \\[1, 3\\]"):
        SkillPlanner.for_level(steered, 4, hold_task())
    with pytest.raises(ValueError, match="level must be in \\[1, 3\\]"):
        SkillPlanner.for_level(steered, 0, hold_task())
    with pytest.raises(TypeError, match="reward must be callable"):
        PlanningTask(3.0, "CartPole-mod-hold")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="value must be callable"):
        PlanningTask(lambda o, f: o[:, 0], "CartPole-mod-hold", value="lqr")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="task must be a PlanningTask"):
        SkillPlanner(PrimitiveCandidates(2, 3), lambda o, f: o)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="more than the 4096"):
        PrimitiveCandidates(2, 13)
    with pytest.raises(ValueError, match="decision interval"):
        SkillPlanner.for_level(steered, 2, hold_task(), steps=0)
    planner = SkillPlanner.for_level(steered, 1, hold_task(), grid_points=2)
    with pytest.raises(ValueError, match="NaN"):
        planner.predict(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="observation must have shape"):
        planner.predict(np.zeros(3))


def test_shared_task_rewards() -> None:
    obs = np.array([[3.2, 0.0, 0.1, 0.0], [3.2, 0.0, 0.3, 0.0], [4.0, 0.0, 0.0, 0.0]])
    shaped, band = hold_reward(obs, 3.0, 1.0, 0.5, 0.2)
    assert shaped == pytest.approx([np.exp(-0.5 * 0.04), 0.0, np.exp(-0.5)])
    assert band.tolist() == [True, False, False]
    sparse, _ = hold_reward(obs, 3.0, 1.0, 0.5, 0.2, sparse=True)
    assert sparse.tolist() == [1.0, 0.0, 0.0]
    env = gym.make("CartPole-mod-hold-sparse")
    env.reset(seed=0)
    env.unwrapped.set_state(np.array([3.0, 0.0, 0.0, 0.0]))
    _, reward, *_ = env.step(1)
    assert reward == 1.0
    left = gym.make("CartPole-mod-travel", target_x=-0.02)
    left.reset(seed=0)
    left.unwrapped.set_state(np.array([0.0, -2.0, 0.0, 0.0]))
    _, reward, terminated, _, info = left.step(0)
    assert reward == 1.0 and terminated and info["is_success"]

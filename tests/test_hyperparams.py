"""skill_agent_kwargs: SB3 settings rescaled to a skill's length, the examples' yaml, and PPO running with them."""

from __future__ import annotations

import pathlib
import re

import gymnasium as gym
import pytest
from conftest import tiny_model
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_hlsl import SkillWrapper, skill_agent_kwargs
from sb3_hlsl.hyperparams import DEFAULT_GAMMA_STEP

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples" / "hyperparams"


@pytest.mark.parametrize(("steps", "n_steps", "batch_size"), [(7, 320, 64), (49, 42, 21), (490, 8, 4)])
def test_ppo_rollouts_are_about_2048_primitive_steps(steps: int, n_steps: int, batch_size: int):
    kwargs = skill_agent_kwargs(steps, "PPO")
    assert kwargs["n_steps"] == n_steps and kwargs["batch_size"] == batch_size
    assert kwargs["n_steps"] % kwargs["batch_size"] == 0  # whole minibatches
    assert kwargs["batch_size"] <= kwargs["n_steps"] // 2  # >= 2 minibatches per epoch
    assert kwargs["gamma"] == pytest.approx(0.99 ** (steps / 7))  # 0.99 per 7 primitive steps
    assert kwargs["learning_rate"] == (3e-4 if steps == 7 else 1e-3)
    split = skill_agent_kwargs(steps, "PPO", n_envs=4)
    assert (split["n_steps"] * 4) % split["batch_size"] == 0
    assert abs(split["n_steps"] * 4 * steps - 2048) <= 4 * 64 * steps or split["n_steps"] == 8


def test_the_discount_is_per_primitive_step():
    for steps in (1, 7, 49, 490):
        assert skill_agent_kwargs(steps, "SAC")["gamma"] == pytest.approx(DEFAULT_GAMMA_STEP**steps)
    assert skill_agent_kwargs(49, "sac", gamma_step=0.999)["gamma"] == pytest.approx(0.999**49)


def test_reads_the_skill_length_from_wrappers_and_rejects_the_rest():
    model = tiny_model()
    env = SkillWrapper(gym.make("CartPole-mod"), model, level=2)
    assert skill_agent_kwargs(env) == skill_agent_kwargs(env.skill_steps)
    vec = DummyVecEnv([lambda: SkillWrapper(gym.make("CartPole-mod"), model, level=3)])
    assert skill_agent_kwargs(vec, "SAC") == skill_agent_kwargs(490, "SAC")
    with pytest.raises(TypeError, match="no skill_steps"):
        skill_agent_kwargs(gym.make("CartPole-mod"))
    with pytest.raises(ValueError, match="no recommendation for 'A2C'"):
        skill_agent_kwargs(49, "A2C")
    with pytest.raises(ValueError, match="gamma_step"):
        skill_agent_kwargs(49, gamma_step=1.5)


def test_ppo_updates_with_them_through_the_wrapper():
    model = tiny_model()
    env = SkillWrapper(gym.make("CartPole-mod"), model, level=2)
    kwargs = skill_agent_kwargs(env, "PPO")
    agent = PPO("MlpPolicy", env, **kwargs, n_epochs=1, seed=0, device="cpu")
    agent.learn(2 * kwargs["n_steps"])
    assert agent.num_timesteps == 2 * kwargs["n_steps"] and agent._n_updates >= 2  # two rollouts, real updates


@pytest.mark.parametrize("algo", ["PPO", "SAC"])
def test_the_rl_zoo_yaml_matches(algo: str):
    text = (EXAMPLES / f"{algo.lower()}.yml").read_text()
    active = dict(re.findall(r"^  (\w+): ([^\s#]+)$", text, flags=re.M))
    level3 = dict(re.findall(r"^#  (\w+): (\S+)$", text, flags=re.M))
    for values, steps in ((active, 49), (level3, 490)):
        for key, expected in skill_agent_kwargs(steps, algo).items():
            assert float(values[key]) == pytest.approx(expected, rel=1e-5), (key, steps)
    assert "level: 2" in text and "sb3_hlsl.wrappers.SkillWrapper" in text

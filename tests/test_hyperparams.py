"""skill_agent_kwargs: SB3 settings rescaled to a skill's length, the examples' yaml, and PPO running with them."""

from __future__ import annotations

import pathlib
import re

import gymnasium as gym
import pytest
from conftest import tiny_model
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_hlsl import SkillWrapper, recommended_skill_steps, skill_agent_kwargs
from sb3_hlsl.hyperparams import DEFAULT_GAMMA_STEP, PPO_GAMMA_STEP, RECOMMENDED_PPO_ENVS, learn_timesteps

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples" / "hyperparams"


@pytest.mark.parametrize(("steps", "n_envs", "n_steps", "batch_size"),
                         [(7, 8, 32, 64), (7, 1, 256, 64), (7, 4, 64, 64), (49, 1, 32, 16), (49, 8, 8, 32),
                          (490, 1, 8, 4)])
def test_ppo_rollouts_are_about_2048_primitive_steps(steps: int, n_envs: int, n_steps: int, batch_size: int):
    kwargs = skill_agent_kwargs(steps, "PPO", n_envs=n_envs)
    assert kwargs["n_steps"] == n_steps and kwargs["batch_size"] == batch_size
    rollout = kwargs["n_steps"] * n_envs
    assert rollout % kwargs["batch_size"] == 0  # whole minibatches
    assert kwargs["batch_size"] <= rollout // 2 or rollout == 64  # >= 2 minibatches, or one of 64
    assert rollout * steps <= 2048 or kwargs["n_steps"] == 8  # never past the target, except the 8-decision floor
    assert kwargs["n_steps"] & (kwargs["n_steps"] - 1) == 0  # a power of two
    # the rl-zoo3 CartPole-v1 recipe the tuning study kept (docs/downstream.md)
    assert kwargs["gamma"] == pytest.approx(0.98 ** (steps / 7))
    assert (kwargs["n_epochs"], kwargs["gae_lambda"]) == (20, 0.8)
    assert kwargs["policy_kwargs"] == {"log_std_init": -0.5}
    # rl-zoo3's lin_1e-3 and lin_0.2: linear in SB3's progress_remaining, down to 0 at the end
    for key, start in (("learning_rate", 1e-3), ("clip_range", 0.2)):
        schedule = kwargs[key]
        assert [schedule(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([start, start / 2, 0.0]), key


def test_sac_is_the_default_and_its_values():
    kwargs = skill_agent_kwargs(7)
    assert kwargs == skill_agent_kwargs(7, "SAC")
    assert kwargs == {"learning_starts": 50, "batch_size": 64, "buffer_size": 100_000, "train_freq": 1,
                      "gradient_steps": 1, "gamma": pytest.approx(0.99), "learning_rate": 1e-3}


@pytest.mark.parametrize(("steps", "gradient_steps"), [(1, 1), (7, 1), (14, 2), (49, 7), (490, 8)])
def test_sac_reuses_samples_in_proportion_to_the_skill_length(steps: int, gradient_steps: int):
    assert skill_agent_kwargs(steps, "SAC")["gradient_steps"] == gradient_steps


def test_the_discount_is_per_primitive_step():
    for steps in (1, 7, 49, 490):
        assert skill_agent_kwargs(steps, "SAC")["gamma"] == pytest.approx(DEFAULT_GAMMA_STEP**steps)
        assert skill_agent_kwargs(steps, "PPO")["gamma"] == pytest.approx(PPO_GAMMA_STEP**steps)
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


def test_recommended_skill_steps_shorten_ppo_at_level_1_and_sac_at_level_2():
    assert recommended_skill_steps("PPO", 1) == recommended_skill_steps(PPO, 1) == 3
    assert recommended_skill_steps("SAC", 2) == recommended_skill_steps(SAC, 2) == 7
    assert recommended_skill_steps("SAC", 2, sparse=True) is None  # sparse rewards: whole level-2 skills
    assert recommended_skill_steps("PPO", 1, sparse=True) == 3  # not measured on sparse tasks: unchanged
    assert [recommended_skill_steps(a, lv) for a, lv in (("PPO", 2), ("PPO", 3), ("SAC", 1), ("SAC", 3))] == [None] * 4
    # None is the wrapper's own default, so the result can always be passed on as skill_steps
    model = tiny_model()  # the default horizons: 7 / 49 / 490
    for algo, level, steps in (("SAC", 1, 7), ("PPO", 1, 3), ("SAC", 2, 7), ("PPO", 2, 49)):
        env = SkillWrapper(gym.make("CartPole-mod"), model, level=level,
                           skill_steps=recommended_skill_steps(algo, level))
        assert env.skill_steps == steps, (algo, level)
    with pytest.raises(ValueError, match="no recommendation for 'A2C'"):
        recommended_skill_steps("A2C", 1)
    with pytest.raises(ValueError, match="level must be an int >= 1"):
        recommended_skill_steps("PPO", 0)


def test_ppo_updates_with_them_through_the_wrapper(tmp_path):
    model = tiny_model()
    env = SkillWrapper(gym.make("CartPole-mod"), model, level=2)
    kwargs = {**skill_agent_kwargs(env, "PPO"), "n_epochs": 1}
    agent = PPO("MlpPolicy", env, **kwargs, seed=0, device="cpu")
    assert float(agent.policy.log_std.detach()[0]) == -0.5  # policy_kwargs reach the policy
    agent.learn(2 * kwargs["n_steps"])
    assert agent.num_timesteps == 2 * kwargs["n_steps"] and agent._n_updates >= 2  # two rollouts, real updates
    # the schedules decay over learn's total_timesteps (SB3 sets the rate before each update from
    # the progress so far): the first update ran at half the rate, the last one at the end, 0
    assert agent._current_progress_remaining == pytest.approx(0.0)
    assert agent.policy.optimizer.param_groups[0]["lr"] == 0.0
    assert agent.learning_rate(0.5) == pytest.approx(0.5e-3)
    # they survive a save / load (SB3 pickles them into the zip)
    agent.save(tmp_path / "ppo.zip")
    loaded = PPO.load(tmp_path / "ppo.zip", device="cpu")
    assert loaded.clip_range(0.25) == pytest.approx(0.05)


@pytest.mark.parametrize("algo", ["PPO", "SAC"])
def test_the_rl_zoo_yaml_matches(algo: str):
    """The yaml's active block is level 1, its commented block level 2: recommended_skill_steps or the horizon."""
    text = (EXAMPLES / f"{algo.lower()}.yml").read_text()
    active = dict(re.findall(r"^  (\w+): ([^\s#]+)$", text, flags=re.M))
    level2 = dict(re.findall(r"^#  (\w+): (\S+)$", text, flags=re.M))
    wrapper = dict(re.findall(r"^        (\w+): (\S+)$", text, flags=re.M))  # the SkillWrapper's kwargs
    steps1 = recommended_skill_steps(algo, 1)
    assert wrapper.get("skill_steps") == (None if steps1 is None else str(steps1))
    steps1 = steps1 or 7
    steps2 = recommended_skill_steps(algo, 2)
    assert (f"skill_steps: {steps2}" in text.split("# level 2")[1]) == (steps2 is not None)
    steps2 = steps2 or 49
    assert abs(int(active["n_timesteps"]) * steps1 - 200_000) <= 1_000  # decisions in 200k primitive steps
    n_envs = RECOMMENDED_PPO_ENVS if algo == "PPO" else 1
    for values, steps in ((active, steps1), (level2, steps2)):
        if algo == "PPO":
            assert int(values["n_envs"]) == n_envs
        for key, expected in skill_agent_kwargs(steps, algo, n_envs=n_envs).items():
            if key == "policy_kwargs":
                assert values[key] == f'"dict({", ".join(f"{k}={v}" for k, v in expected.items())})"', key
            elif callable(expected):  # a linear schedule: rl-zoo3 writes it lin_<start>
                assert values[key].startswith("lin_"), key
                assert float(values[key][4:]) == pytest.approx(expected(1.0)) and expected(0.0) == 0.0, key
            else:
                assert float(values[key]) == pytest.approx(expected, rel=1e-5), (key, steps)
    assert "level: 1" in text and "sb3_hlsl.wrappers.SkillWrapper" in text and "CartPole-mod-hold" in text


def test_the_continuous_control_yaml_matches_for_every_env():
    """Every env block of sac_continuous.yml is skill_agent_kwargs(7, "SAC") over level 1, 100k/1M primitive steps."""
    text = (EXAMPLES / "sac_continuous.yml").read_text()
    blocks = re.split(r"^(?=\S[^\n]*:\n)", text, flags=re.M)
    envs = {}
    for block in blocks:
        head = re.match(r"^([^#\s][^:\n]*):\n", block)
        if head:
            envs[head.group(1)] = dict(re.findall(r"^  (\w+): ([^\s#]+)$", block, flags=re.M))
    assert set(envs) == {"MountainCarContinuous-v0", "Pendulum-v1", "sb3_hlsl/Hopper-v5"}
    for env_id, values in envs.items():
        for key, expected in skill_agent_kwargs(7, "SAC").items():
            assert float(values[key]) == pytest.approx(expected, rel=1e-5), (env_id, key)
        assert int(values["n_timesteps"]) * 7 in (100_100, 1_000_300), env_id
    assert text.count("level: 1") == 3


def test_learn_timesteps_counts_decisions_only_where_a_schedule_needs_them():
    ppo, sac = skill_agent_kwargs(3, "PPO", n_envs=8), skill_agent_kwargs(7, "SAC")
    assert learn_timesteps(ppo, 200_000, 3) == 66_667  # PPO's linear schedules end with the budget
    assert learn_timesteps(sac, 200_000, 7) == 200_000  # SAC: the primitive budget alone ends the run
    agent = PPO("MlpPolicy", gym.make("CartPole-v1"), **{**ppo, "n_steps": 8}, device="cpu")
    assert learn_timesteps(agent, 200_000, 3) == 66_667  # the agent itself works as well

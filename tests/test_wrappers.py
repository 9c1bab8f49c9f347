"""SkillWrapper: env-checker compliance, SMDP step semantics, equality with ``rollout``, SB3 agents, errors."""

from __future__ import annotations

import math
import warnings
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import tiny_model
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import SubprocVecEnv

import sb3_hlsl  # noqa: F401  (registers the envs)
from sb3_hlsl import CartPoleModEnv, SkillWrapper
from sb3_hlsl.envs import make_batch_env
from sb3_hlsl.envs.testing import ToyEnv6x3
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.wrappers import DEFAULT_LATENT_SCALE, ObservationBound, PrimitiveStepBudget, default_skill_steps

UPRIGHT = np.zeros(4)


class ActionRecorder(gym.Wrapper):
    """Records every primitive action and reward that passes through (placed under the SkillWrapper)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.actions: list[int] = []
        self.rewards: list[float] = []

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        self.actions.append(int(action))
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.rewards.append(float(reward))
        return obs, reward, terminated, truncated, info


class StepIndexReward(gym.Wrapper):
    """Reward = the step's index in the episode (1, 2, 3, ...): sums over an option are known in closed form."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.t = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        self.t += 1
        return obs, float(self.t), terminated, truncated, info


def wide_cartpole(max_episode_steps: int | None = None) -> gym.Env:
    """CartPole-mod whose pole never "falls": long skills run their full horizon whatever they do."""
    env: gym.Env = CartPoleModEnv(theta_threshold_radians=1e6, x_threshold=1e9)
    return env if max_episode_steps is None else gym.wrappers.TimeLimit(env, max_episode_steps)


def upright_reset(env: SkillWrapper, seed: int = 0) -> np.ndarray:
    env.reset(seed=seed)
    return env.set_state(UPRIGHT)


def steer(model: Any) -> Any:
    """Hand-set every decoder so actions and sub-skills depend strongly on z AND the state.

    The quick-schedule test models collapse (every z gives the same actions), which would let a
    wrapper that ignores or mis-scales z pass the comparison with ``rollout``. Here each decoder
    computes a fixed linear form v of (x_dot, theta, theta_dot, z0, z1) through ReLU pairs
    relu(v), relu(-v): the primitive logits are (0, v) (a balancing controller biased by z), the
    code decoders output 2.5 * tanh(v). Different z give different 490-step action sequences.
    """
    forms = {
        0: (torch.tensor([[0.3, 10.0, 3.0, 1.0, 0.3]]), torch.tensor([[0.0], [1.0]])),
        1: (torch.tensor([[0.5, 2.0, 0.5, 1.0, -0.5], [-0.5, 1.0, 0.3, 0.5, 1.0]]), torch.eye(2)),
        2: (torch.tensor([[-0.3, 1.5, 0.2, -1.0, 0.7], [0.4, -1.0, 0.6, 0.8, 0.6]]), torch.eye(2)),
    }
    with torch.no_grad():
        for i, level in enumerate(model.hierarchy.levels):
            v, c = forms[i]
            k = v.shape[0]
            decoder = level.decoder
            linears = [m for m in decoder.trunk if isinstance(m, torch.nn.Linear)]
            for p in decoder.parameters():
                p.zero_()
            linears[0].weight[0 : 2 * k : 2] = v
            linears[0].weight[1 : 2 * k : 2] = -v
            for lin in linears[1:]:
                lin.weight[: 2 * k, : 2 * k] = torch.eye(2 * k)
            decoder.head.weight[:, 0 : 2 * k : 2] = c
            decoder.head.weight[:, 1 : 2 * k : 2] = -c
    return model


@pytest.fixture(scope="module")
def steered_model() -> Any:
    return steer(tiny_model())


@pytest.fixture(scope="module")
def model_path(trained_model, tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("skill_wrapper") / "hlsl.zip"
    trained_model.save(path)
    return str(path)


# ---------------------------------------------------------------------------------------------- spaces, checkers
def test_spaces_and_horizons(trained_model) -> None:
    env = SkillWrapper(gym.make("CartPole-mod"), trained_model, level=2)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert env.observation_space == gym.make("CartPole-mod").observation_space
    assert [default_skill_steps(3, 7, 10, lv) for lv in (1, 2, 3)] == [7, 49, 490]
    assert default_skill_steps(2, 7, 10, 2) == 70  # a 2-level model's top level runs its full horizon
    assert [SkillWrapper(gym.make("CartPole-mod"), trained_model, lv).skill_steps for lv in (1, 2, 3)] == [7, 49, 490]
    assert SkillWrapper(gym.make("CartPole-mod"), trained_model, 3, skill_steps=5).skill_steps == 5


@pytest.mark.parametrize("level", [1, 3])
def test_gymnasium_check_env(trained_model, level: int) -> None:
    env = SkillWrapper(gym.make("CartPole-mod"), trained_model, level=level, skill_steps=None if level == 1 else 20)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*Box observation space m.* is .*infinity.*")  # CartPole's
        gym_check_env(env, skip_render_check=True)  # incl. the close check, which rebuilds it from env.spec


def test_sb3_check_env_no_warnings(trained_model) -> None:
    env = SkillWrapper(Monitor(gym.make("CartPole-mod")), trained_model, level=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)


def test_spec_is_rebuildable_from_a_path(model_path: str) -> None:
    env = SkillWrapper(gym.make("CartPole-mod"), model_path, level=2)
    again = env.spec.make()  # type: ignore[union-attr]
    assert isinstance(again, SkillWrapper) and again.level == 2 and again.spec.to_json()  # type: ignore[union-attr]


# ---------------------------------------------------------------------------------------------- SMDP semantics
def test_truncation_mid_skill_shortens_the_last_option(trained_model) -> None:
    env = SkillWrapper(wide_cartpole(max_episode_steps=17), trained_model, level=1)
    upright_reset(env)
    results = [env.step(np.zeros(2, np.float32)) for _ in range(3)]
    assert [r[4]["skill_steps"] for r in results] == [7, 7, 3]
    assert [r[3] for r in results] == [False, False, True]  # truncated only on the last one
    assert not any(r[2] for r in results)
    # a level-3 skill (490 steps) cut by a 100-step limit: one option of 100 steps
    env3 = SkillWrapper(wide_cartpole(max_episode_steps=100), trained_model, level=3)
    upright_reset(env3)
    _, _, terminated, truncated, info = env3.step(np.full(2, 0.5, np.float32))
    assert (info["skill_steps"], terminated, truncated) == (100, False, True)


def test_early_termination_propagates(trained_model) -> None:
    inner = ActionRecorder(gym.make("CartPole-mod"))
    env = SkillWrapper(inner, trained_model, level=2)
    env.reset(seed=0)
    env.set_state(np.array([0.0, 0.0, 0.78, 3.0]))  # 44.7 degrees and falling: ends within 2 steps
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert terminated and not truncated
    assert 1 <= info["skill_steps"] <= 2 < env.skill_steps
    assert info["skill_steps"] == len(inner.actions)
    assert reward == pytest.approx(sum(inner.rewards))


def test_reward_is_the_sum_of_inner_rewards(trained_model) -> None:
    env = SkillWrapper(StepIndexReward(wide_cartpole()), trained_model, level=1)
    upright_reset(env)
    rewards = [float(env.step(np.array([0.3, -0.7], np.float32))[1]) for _ in range(3)]
    assert rewards == [sum(range(1, 8)), sum(range(8, 15)), sum(range(15, 22))]  # 28, 77, 126


def test_discounted_rewards_and_option_discount(trained_model) -> None:
    gamma = 0.9
    env = SkillWrapper(StepIndexReward(wide_cartpole()), trained_model, level=1, gamma=gamma)
    upright_reset(env)
    _, reward, _, _, info = env.step(np.zeros(2, np.float32))
    assert float(reward) == pytest.approx(sum(gamma**i * (i + 1) for i in range(7)))
    assert info["option_discount"] == pytest.approx(gamma**7)


def test_task_reward_on_top_of_cartpole_mod(trained_model) -> None:
    """A wrapped env (the speed task's reward over CartPole-mod): rewards are the task's, summed."""
    recorder = ActionRecorder(gym.make("CartPole-mod-speed"))
    env = SkillWrapper(Monitor(recorder), trained_model, level=2)
    env.reset(seed=1)
    total, steps = 0.0, 0
    for _ in range(50):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += float(reward)
        steps += info["skill_steps"]
        assert "is_success" in info  # the task's info is forwarded
        if terminated or truncated:
            assert info["episode"]["l"] == steps  # Monitor inside counts primitive steps
            assert info["episode"]["r"] == pytest.approx(total, abs=1e-5)
            break
    assert total == pytest.approx(sum(recorder.rewards))
    assert steps == len(recorder.actions)


@pytest.mark.parametrize("level", [1, 2, pytest.param(3, marks=pytest.mark.slow)])
def test_primitive_actions_equal_rollout(steered_model, level: int) -> None:
    """The wrapper and ``rollout`` run the same skill from the same state: identical primitive actions."""
    hierarchy = steered_model.hierarchy
    recorder = ActionRecorder(gym.make("CartPole-mod"))
    env = SkillWrapper(recorder, steered_model, level=level)
    rng = np.random.default_rng(level)
    sequences = set()
    for trial in range(4):
        env.reset(seed=trial)
        start = rng.uniform(-0.05, 0.05, 4)
        start[1] = rng.uniform(-1.0, 1.0)  # a moving cart, so the start differs from reset's
        env.set_state(start)
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        recorder.actions.clear()
        _, _, terminated, _, info = env.step(action)
        z = torch.from_numpy(DEFAULT_LATENT_SCALE * action).unsqueeze(0)
        batch, _ = rollout(
            hierarchy, level, z, make_batch_env("CartPole-mod", 1, time_limit=False), start_states=start[None]
        )
        n = info["skill_steps"]
        assert n == min(env.skill_steps, int(batch.lengths[0]))
        assert recorder.actions == batch.actions[0, :n].tolist()
        assert terminated == (n < env.skill_steps)
        sequences.add(tuple(recorder.actions))
    assert len(sequences) == 4  # the comparison is not vacuous: every skill acted differently


def test_interrupt_ends_a_skill_where_the_predicate_first_holds(steered_model) -> None:
    """An interrupted skill is the uninterrupted one cut after the first step whose observation trips the bound."""
    start = np.array([0.0, 0.8, 0.0, 0.0])  # a moving cart: the steered level-2 skill tilts the pole as it brakes
    action = np.array([0.9, -0.7], np.float32)
    full_rec = ActionRecorder(wide_cartpole())
    full = SkillWrapper(full_rec, steered_model, level=2)
    upright_reset(full)
    full.set_state(start)
    _, full_reward, _, _, full_info = full.step(action)
    assert full_info["interrupted"] is False and full_info["skill_steps"] == 49
    # replay the recorded actions to get the angle after every step
    thetas = []
    replay = wide_cartpole()
    replay.reset(seed=0)
    replay.unwrapped.set_state(start)
    for a in full_rec.actions:
        obs, *_ = replay.step(a)
        thetas.append(abs(float(obs[2])))
    bound = float(np.quantile(thetas[:40], 0.5))  # tripped somewhere inside the skill, not at its first step
    first = next(i for i, th in enumerate(thetas) if th > bound) + 1  # primitive steps run when it trips
    assert 1 <= first < 49
    cut_rec = ActionRecorder(wide_cartpole())
    cut = SkillWrapper(cut_rec, steered_model, level=2, interrupt=ObservationBound(2, bound))
    upright_reset(cut)
    cut.set_state(start)
    obs, reward, terminated, truncated, info = cut.step(action)
    assert info["interrupted"] is True and info["skill_steps"] == first
    assert cut_rec.actions == full_rec.actions[:first]
    assert reward == pytest.approx(sum(full_rec.rewards[:first]))
    assert abs(obs[2]) > bound and not (terminated or truncated)
    # a bound never reached changes nothing
    never_rec = ActionRecorder(wide_cartpole())
    never = SkillWrapper(never_rec, steered_model, level=2, interrupt=ObservationBound(2, 1e9))
    upright_reset(never)
    never.set_state(start)
    _, never_reward, _, _, never_info = never.step(action)
    assert never_info["interrupted"] is False and never_rec.actions == full_rec.actions
    assert never_reward == full_reward


def test_interrupt_bad_input(steered_model) -> None:
    with pytest.raises(TypeError, match="interrupt must be None or a callable"):
        SkillWrapper(gym.make("CartPole-mod"), steered_model, level=1, interrupt=0.2)  # type: ignore[arg-type]
    env = SkillWrapper(gym.make("CartPole-mod"), steered_model, level=1, interrupt=lambda obs: obs > 0.0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must return one bool for one observation"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="bound must be >= 0"):
        ObservationBound(2, -1.0)
    with pytest.raises(TypeError, match="index must be an int"):
        ObservationBound(2.0, 1.0)  # type: ignore[arg-type]


def test_skills_differ_and_balance(steered_model) -> None:
    """With the steered model, different actions are different behaviours (not one collapsed skill)."""
    finals = []
    for a in ([-1.0, -1.0], [1.0, 1.0], [1.0, -1.0]):
        env = SkillWrapper(gym.make("CartPole-mod"), steered_model, level=3)
        env.reset(seed=0)
        obs, reward, terminated, _, info = env.step(np.array(a, np.float32))
        assert (info["skill_steps"], float(reward), terminated) == (490, 490.0, False)
        finals.append(obs)
    assert len({tuple(np.round(f, 4)) for f in finals}) == 3


def test_state_changed_behind_the_wrappers_back(steered_model) -> None:
    env = SkillWrapper(gym.make("CartPole-mod"), steered_model, level=1)
    env.reset(seed=0)
    env.unwrapped.set_state(np.array([0.0, 0.5, 0.1, 0.0]))  # the wrapper still holds reset's observation
    with pytest.raises(RuntimeError, match=r"stale observation; use SkillWrapper\.set_state"):
        env.step(np.zeros(2, np.float32))
    obs = env.set_state(np.array([0.0, 0.5, 0.1, 0.0]))
    assert np.array_equal(obs, np.array([0.0, 0.5, 0.1, 0.0], np.float32))
    env.step(np.zeros(2, np.float32))
    with pytest.raises(AttributeError, match="has no set_state method"):
        SkillWrapper(_SixObsTwoActions(), tiny_model(_SixObsTwoActions()), level=1).set_state(np.zeros(6))


def test_stochastic_primitives_are_sampled(steered_model) -> None:
    """``deterministic=False`` draws each primitive action from the policy's softmax instead of its argmax.

    The steered primitive's logits are (0, v) with v = 10 * theta at rest with z = 0 (see :func:`steer`),
    so at theta = 0.1 the policy gives action 1 with probability sigmoid(1) = 0.731: the argmax always
    picks 1, sampling picks it about 73% of the time. One-step skills from the same state make every
    wrapper step one draw.
    """
    state = np.array([0.0, 0.0, 0.1, 0.0])
    p_one = 1.0 / (1.0 + math.exp(-1.0))
    torch.manual_seed(0)
    chosen = {}
    for deterministic in (True, False):
        recorder = ActionRecorder(wide_cartpole())
        env = SkillWrapper(recorder, steered_model, level=1, skill_steps=1, deterministic=deterministic)
        env.reset(seed=0)
        for _ in range(400):
            env.set_state(state)
            env.step(np.zeros(2, np.float32))
        chosen[deterministic] = np.array(recorder.actions)
    assert set(chosen[True].tolist()) == {1}
    assert set(chosen[False].tolist()) == {0, 1}  # sampled actions are valid actions of the inner env
    # 400 Bernoulli(0.731) draws: standard deviation 0.022, so 0.08 is a 3.6-sigma band
    assert abs(chosen[False].mean() - p_one) < 0.08, chosen[False].mean()


def test_untrained_model_works() -> None:
    """The benchmark's control: a constructed, never trained model drives the env like any other."""
    env = SkillWrapper(Monitor(gym.make("CartPole-mod")), tiny_model(), level=2)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert 1 <= info["skill_steps"] <= 49


# ---------------------------------------------------------------------------------------------- SB3 agents
def _actor_weights(model: Any) -> list[torch.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


def test_ppo_and_sac_learn_on_the_wrapper(trained_model) -> None:
    for algo, kwargs, steps in (
        (PPO, {"n_steps": 16, "batch_size": 8, "n_epochs": 2}, 32),
        (SAC, {"learning_starts": 8, "batch_size": 8, "buffer_size": 200, "train_freq": 1}, 24),
    ):
        env = SkillWrapper(Monitor(gym.make("CartPole-mod")), trained_model, level=1)
        agent = algo("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [16]}, **kwargs)
        before = _actor_weights(agent)
        agent.learn(steps)
        after = _actor_weights(agent)
        assert agent.num_timesteps >= steps
        assert any(not torch.equal(a, b) for a, b in zip(before, after)), f"{algo.__name__} did not update"
        action, _ = agent.predict(env.reset(seed=0)[0], deterministic=True)
        assert env.action_space.contains(action)


def test_primitive_step_budget_stops_ppo(steered_model) -> None:
    env = SkillWrapper(Monitor(gym.make("CartPole-mod-speed")), steered_model, level=2)
    budget = PrimitiveStepBudget(1200)
    agent = PPO("MlpPolicy", env, n_steps=8, batch_size=8, n_epochs=1, seed=0, device="cpu")
    agent.learn(10_000, callback=budget)  # the callback, not total_timesteps, ends training
    assert 1200 <= budget.primitive_steps < 1200 + 49
    assert agent.num_timesteps < 1200 // 10  # wrapper steps
    # Monitor inside: the recorded episodes are full primitive-step episodes of the task
    assert budget.episodes and all(0 <= r <= 1000 and s in (True, False) for _, r, s in budget.episodes)
    assert [e[0] for e in budget.episodes] == sorted(e[0] for e in budget.episodes)
    flat = PrimitiveStepBudget(40)
    PPO("MlpPolicy", gym.make("CartPole-mod"), n_steps=16, batch_size=8, n_epochs=1, device="cpu").learn(1000, flat)
    assert flat.primitive_steps == 40  # no skill_steps in info: one primitive step per agent step
    with pytest.raises(ValueError, match="budget must be >= 1"):
        PrimitiveStepBudget(0)


# ---------------------------------------------------------------------------------------------- model as a path
def test_model_given_as_a_path(model_path: str, trained_model) -> None:
    env = SkillWrapper(gym.make("CartPole-mod"), model_path, level=1)
    ref = SkillWrapper(gym.make("CartPole-mod"), trained_model, level=1)
    a = np.array([0.2, -0.4], np.float32)
    env.reset(seed=3)
    ref.reset(seed=3)
    assert np.array_equal(env.step(a)[0], ref.step(a)[0])


def _make_worker_env(path: str) -> gym.Env:
    return SkillWrapper(Monitor(gym.make("CartPole-mod")), path, level=2)


def test_model_path_in_subproc_vec_env(model_path: str) -> None:
    vec = SubprocVecEnv([lambda: _make_worker_env(model_path) for _ in range(2)], start_method="fork")
    try:
        vec.seed(0)
        obs = vec.reset()
        assert obs.shape == (2, 4)
        for _ in range(3):
            obs, rewards, _, infos = vec.step(np.zeros((2, 2), np.float32))
            assert all(1 <= info["skill_steps"] <= 49 for info in infos)
            assert np.all(rewards == [info["skill_steps"] for info in infos])  # CartPole-mod: 1 per step
    finally:
        vec.close()


# ---------------------------------------------------------------------------------------------- errors
@pytest.mark.parametrize("level", [0, 4, True, 2.0])
def test_level_the_model_does_not_have(trained_model, level: Any) -> None:
    with pytest.raises(ValueError, match=r"level must be in \[1, 3\] for this 3-level HLSL model"):
        SkillWrapper(gym.make("CartPole-mod"), trained_model, level=level)


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([1.5, 0.0], np.float32), "outside the Box"),
        (np.array([0.0, -1.01], np.float32), "outside the Box"),
        (np.array([np.nan, 0.0], np.float32), "NaN or inf"),
        (np.array([0.0, np.inf], np.float32), "NaN or inf"),
        (np.zeros(3, np.float32), r"action must have shape \(2,\)"),
    ],
)
def test_bad_actions(trained_model, action: np.ndarray, match: str) -> None:
    env = SkillWrapper(gym.make("CartPole-mod"), trained_model, level=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


def test_model_trained_on_other_spaces() -> None:
    toy_model = tiny_model(ToyEnv6x3())  # 6 observations, 3 actions
    with pytest.raises(ValueError, match=r"action space .* differs from the model's"):
        SkillWrapper(gym.make("CartPole-mod"), toy_model, level=1)
    with pytest.raises(ValueError, match=r"observation space .* differs from the model's"):
        SkillWrapper(_SixObsTwoActions(), tiny_model(), level=1)


class _SixObsTwoActions(gym.Env):
    """Right action space (Discrete(2)), wrong observation size: the observation check must fire."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    action_space = gym.spaces.Discrete(2)


def test_other_bad_arguments(trained_model, tmp_path) -> None:
    with pytest.raises(TypeError, match="model must be an HLSL instance or the path"):
        SkillWrapper(gym.make("CartPole-mod"), 123, level=1)
    with pytest.raises(FileNotFoundError, match="no HLSL model at"):
        SkillWrapper(gym.make("CartPole-mod"), str(tmp_path / "missing.zip"), level=1)
    with pytest.raises(ValueError, match="skill_steps must be >= 1"):
        SkillWrapper(gym.make("CartPole-mod"), trained_model, level=1, skill_steps=0)
    with pytest.raises(ValueError, match="latent_scale must be > 0"):
        SkillWrapper(gym.make("CartPole-mod"), trained_model, level=1, latent_scale=-1.0)
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        SkillWrapper(gym.make("CartPole-mod"), trained_model, level=1, gamma=1.5)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        SkillWrapper(gym.make("CartPole-mod"), trained_model, level=1).step(np.zeros(2, np.float32))
    assert math.isclose(DEFAULT_LATENT_SCALE, 2.3263478740408408)


class SucceedsOnEvenSeeds(gym.Wrapper):
    """``info["is_success"]``: False until the episode's last step, then whether its reset seed was even."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.even_seed = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self.even_seed = seed is not None and seed % 2 == 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "is_success": self.even_seed and (terminated or truncated)}


class ZeroSkill:
    """The skill a = 0 for every observation of the batch, with SB3's ``predict`` signature."""

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        assert isinstance(observation, np.ndarray) and observation.ndim == 2  # a batch of Box observations
        return np.zeros((len(observation), 2), dtype=np.float32), state


def test_evaluate_task_reads_the_inner_monitor_and_needs_it() -> None:
    """Task returns come from the Monitor inside the SkillWrapper, in primitive steps; episode k uses seed + k."""
    from sb3_hlsl.evaluation.downstream import evaluate_task

    model = tiny_model()

    def make_env() -> SkillWrapper:
        return SkillWrapper(Monitor(SucceedsOnEvenSeeds(gym.make("CartPole-mod"))), model, level=2)

    returns, successes = evaluate_task(ZeroSkill(), make_env(), n_episodes=4, seed=3)
    # The same episodes by hand: reset episode k with seed 3 + k, step the zero skill until the end.
    env = make_env()
    expected_returns, expected_lengths = [], []
    for k in range(4):
        env.reset(seed=3 + k)
        total, steps, done = 0.0, 0, False
        while not done:
            _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
            total += float(reward)
            steps += info["skill_steps"]
            done = terminated or truncated
        expected_returns.append(total)
        expected_lengths.append(steps)
    assert returns == pytest.approx(expected_returns, abs=1e-5)
    # CartPole-mod pays 1 per primitive step: the return is the episode length in primitive steps,
    # not in skills (a level-2 skill runs up to 49 of them).
    assert returns == pytest.approx(expected_lengths) and max(expected_lengths) > 1
    assert len(set(expected_lengths)) > 1  # the seeds give different episodes, so the order is checked
    assert successes == [False, True, False, True]  # seeds 3, 4, 5, 6: the last step's is_success
    assert evaluate_task(ZeroSkill(), make_env(), n_episodes=0, seed=0) == ([], [])
    with pytest.raises(ValueError, match="needs a Monitor inside"):
        evaluate_task(ZeroSkill(), SkillWrapper(gym.make("CartPole-mod"), model, level=2), n_episodes=1, seed=0)

"""HLSL as an SB3 algorithm (mirrors sb3-contrib's tests/test_run.py): construction, learn, predict, errors."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import (
    MULTI_ITERATION_SCHEDULE,
    ONE_ITERATION_SCHEDULE,
    QUICK_ITERATIONS,
    TINY,
    RecorderCallback,
    assert_same_weights,
    policy_weights,
    position,
    tiny_model,
    weights_differ,
)
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_hlsl
import sb3_hlsl.training.vae as vae_module
from sb3_hlsl import HLSL, BatchCartPoleMod, CartPoleModEnv, HLSLPolicy, Phase, ScheduleConfig, TrainingDivergedError
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.training.schedule import build_schedule, quick_schedule

#: thresholds so wide that no skill ends early: predict and rollout can be compared over 100+ steps
WIDE = {"theta_threshold_radians": 1e6, "x_threshold": 1e9}


# ---------------------------------------------------------------------------------------------- construction
@pytest.mark.parametrize("form", ["id", "instance", "vec_env"])
def test_env_forms(form: str) -> None:
    env = {
        "id": lambda: "CartPole-mod",
        "instance": lambda: gym.make("CartPole-mod"),
        "vec_env": lambda: DummyVecEnv([lambda: gym.make("CartPole-mod")]),
    }[form]()
    model = tiny_model(env)
    assert model.get_env().num_envs == 1
    assert isinstance(model.policy, HLSLPolicy)
    assert model.n_levels == 3
    # CartPole-mod's networks do not see the cart position
    assert model.policy.obs_indices == (1, 2, 3)
    model.learn(total_timesteps=1)  # one iteration
    assert position(model)[:2] == (1, 0)
    assert model.num_timesteps == model.trainer.env_steps > 0


def test_vec_env_of_several_envs_is_rejected() -> None:
    env = DummyVecEnv([lambda: gym.make("CartPole-mod")] * 2)
    with pytest.raises(ValueError, match="pass one env"):
        tiny_model(env)


@pytest.mark.parametrize("env", ["CartPole-mod", "instance"])
def test_swapped_policy_and_env(env: str) -> None:
    real_env = gym.make("CartPole-mod") if env == "instance" else env
    with pytest.warns(UserWarning, match="takes the env first"):
        model = HLSL("MlpPolicy", real_env, **TINY)
    assert model.policy_class is HLSLPolicy
    assert model.get_env().num_envs == 1
    assert model.observation_space.shape == (4,)


def test_policy_keyword_and_class() -> None:
    assert tiny_model(policy="MlpPolicy").policy_class is HLSLPolicy
    assert tiny_model(policy=HLSLPolicy).policy_class is HLSLPolicy
    assert sb3_hlsl.MlpPolicy is HLSLPolicy


def test_schedule_options() -> None:
    default = HLSL("CartPole-mod", seed=0)  # construct only: the default schedule is long
    assert default.schedule == build_schedule(3)
    assert len(default.schedule) == 19
    assert default.settings_kwargs["grid_points_per_dim"] == 20
    quick = HLSL("CartPole-mod", schedule="quick", seed=0)
    assert quick.schedule == quick_schedule(3)
    assert quick.settings_kwargs["grid_points_per_dim"] == 5  # the quick schedule's small grid
    two_levels = HLSL("CartPole-mod", n_levels=2, seed=0)
    assert two_levels.schedule == build_schedule(2)
    short = HLSL("CartPole-mod", schedule=ScheduleConfig("default", n_cycles=1, n_level2_cycles=0), seed=0)
    assert short.schedule == build_schedule(3, n_cycles=1, n_level2_cycles=0) != default.schedule
    assert HLSL("CartPole-mod", schedule={"name": "default", "n_cycles": 1}, seed=0).schedule == build_schedule(
        3, n_cycles=1)
    with pytest.raises(ValueError, match="'default' schedule only"):
        HLSL("CartPole-mod", schedule=ScheduleConfig("quick", n_cycles=1))
    phases = [Phase(**p) for p in MULTI_ITERATION_SCHEDULE]
    assert tiny_model(schedule=phases).schedule == phases
    assert tiny_model(schedule=MULTI_ITERATION_SCHEDULE).schedule == phases  # dicts work too


# ---------------------------------------------------------------------------------------------- learn
def test_learn_runs_the_whole_schedule(trained_model) -> None:
    t = trained_model.trainer
    assert t.done
    assert t.phase_index == len(trained_model.schedule) == 5
    assert t.iteration == 0
    assert trained_model.num_timesteps == t.env_steps > 0
    assert trained_model._n_updates == t.gradient_steps > 0
    assert trained_model.hierarchy is trained_model.policy.hierarchy


def test_learn_returns_self_and_budget_continues_the_schedule() -> None:
    model = tiny_model()
    assert model.learn(total_timesteps=1) is model  # stops at the first safe point: one iteration
    first = position(model)
    assert first[:2] == (1, 0)
    assert model.num_timesteps == first[2] > 0
    model.learn(total_timesteps=1, reset_num_timesteps=False)
    second = position(model)
    assert second[:2] == (2, 0)
    assert model.num_timesteps == second[2] > first[2]
    assert second[3] > first[3]
    model.learn(reset_num_timesteps=False)  # None: the rest of the schedule
    assert model.trainer.done
    assert model.num_timesteps == model.trainer.env_steps > second[2]
    with pytest.warns(UserWarning, match="already run to its end"):
        model.learn(reset_num_timesteps=False)
    # reset_num_timesteps=True starts the schedule again (from the current weights), counting from 0
    total = model.num_timesteps
    model.learn(total_timesteps=1)
    assert position(model)[:2] == (1, 0)
    assert model.num_timesteps == model.trainer.env_steps < total


@pytest.mark.slow  # three runs; a one-iteration budget: test_learn_returns_self_and_budget_continues_the_schedule
def test_budget_stops_at_the_first_safe_point_past_it() -> None:
    recorder = RecorderCallback()
    tiny_model().learn(callback=recorder)
    steps = recorder.timesteps  # env steps after each iteration
    assert len(steps) == QUICK_ITERATIONS and steps == sorted(steps)
    model = tiny_model()
    model.learn(total_timesteps=steps[1])  # reached exactly at the end of iteration 2
    assert model.num_timesteps == steps[1] and position(model)[:2] == (2, 0)
    model = tiny_model()
    model.learn(total_timesteps=steps[1] + 1)  # passed during iteration 3
    assert model.num_timesteps == steps[2] and position(model)[:2] == (3, 0)


def test_multi_iteration_phases_advance_iteration() -> None:
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE)
    model.learn(total_timesteps=1)
    assert position(model)[:2] == (0, 1)  # inside the first phase
    model.learn(total_timesteps=1, reset_num_timesteps=False)
    assert position(model)[:2] == (1, 0)
    model.learn(total_timesteps=1, reset_num_timesteps=False)
    assert position(model)[:2] == (1, 1)


def test_learn_rejects_negative_budget() -> None:
    with pytest.raises(ValueError, match="total_timesteps must be >= 0"):
        tiny_model().learn(total_timesteps=-1)


def test_callback_gets_one_step_per_iteration() -> None:
    recorder = RecorderCallback()
    model = tiny_model()
    model.learn(callback=recorder)
    assert recorder.n_calls == QUICK_ITERATIONS
    assert recorder.training_started == recorder.training_ended == 1
    assert recorder.rollouts_started == recorder.rollouts_ended == QUICK_ITERATIONS
    assert recorder.timesteps[-1] == model.num_timesteps
    assert [p[:2] for p in recorder.positions] == [(i, 0) for i in range(1, QUICK_ITERATIONS + 1)]


def test_callback_returning_false_stops_training() -> None:
    recorder = RecorderCallback(stop_after=2)
    model = tiny_model()
    model.learn(callback=recorder)
    assert recorder.n_calls == 2
    assert recorder.training_ended == 1
    assert position(model)[:2] == (2, 0)
    assert not model.trainer.done
    assert model.num_timesteps == recorder.timesteps[-1]


def test_function_and_list_callbacks() -> None:
    calls: list[int] = []

    def fn(locals_: dict, globals_: dict) -> bool:
        calls.append(locals_["self"].num_timesteps)
        return len(calls) < 2

    tiny_model(schedule=MULTI_ITERATION_SCHEDULE).learn(callback=fn)  # SB3 wraps it in a ConvertCallback
    assert len(calls) == 2
    first, second = RecorderCallback(stop_after=2), RecorderCallback()
    tiny_model(schedule=MULTI_ITERATION_SCHEDULE).learn(callback=[first, second])
    assert first.n_calls == second.n_calls == 2


@pytest.mark.filterwarnings("ignore::tqdm.TqdmExperimentalWarning")  # SB3 silences it outside pytest
@pytest.mark.parametrize("budget", [None, 1])
def test_progress_bar(budget: int | None, capsys: pytest.CaptureFixture[str]) -> None:
    """The bar counts iterations of the schedule with no budget, primitive env steps with one.

    Read from what the bar prints (rich's final render, "n/total" and the unit): with no budget the
    one-iteration schedule is 1/1 iteration; with a budget of 1 step, training stops at the end of
    the first iteration, so the bar shows every env step that iteration sampled out of 1.
    """
    model = tiny_model(schedule=ONE_ITERATION_SCHEDULE if budget is None else "quick")
    model.learn(total_timesteps=budget, progress_bar=True)
    assert position(model)[:2] == (1, 0)
    captured = capsys.readouterr()
    bar = captured.out + captured.err
    if budget is None:
        assert re.search(r"(?<!\d)1/1(?!\d).*\biteration/s", bar, flags=re.DOTALL), bar
    else:
        assert model.num_timesteps > 1
        assert re.search(rf"(?<!\d){model.num_timesteps}/1(?!\d).*\bstep/s", bar, flags=re.DOTALL), bar


def test_verbose_prints_a_line_per_iteration(capsys: pytest.CaptureFixture[str]) -> None:
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, verbose=1)
    model.learn(total_timesteps=1)
    model.learn(total_timesteps=1, reset_num_timesteps=False)
    out = capsys.readouterr().out
    lines = re.findall(r"^HLSL level (\d) phase +(\d+) iteration (\d+) \|", out, flags=re.MULTILINE)
    assert lines == [("1", "0", "0"), ("1", "0", "1")]
    assert "total_timesteps" in out  # SB3's stdout logger table


def test_verbose_zero_is_silent(capsys: pytest.CaptureFixture[str]) -> None:
    tiny_model(schedule=ONE_ITERATION_SCHEDULE).learn()
    assert capsys.readouterr().out == ""


@pytest.mark.slow  # three runs
def test_seeding() -> None:
    schedule = MULTI_ITERATION_SCHEDULE
    a = policy_weights(tiny_model(schedule=schedule, seed=3).learn())
    b = policy_weights(tiny_model(schedule=schedule, seed=3).learn())
    c = policy_weights(tiny_model(schedule=schedule, seed=4).learn())
    assert_same_weights(a, b)
    assert weights_differ(a, c)


def test_same_seed_same_weights_quick(trained_model, trained_weights) -> None:
    again = tiny_model().learn()
    assert_same_weights(policy_weights(again), trained_weights)
    assert again.num_timesteps == trained_model.num_timesteps


# ---------------------------------------------------------------------------------------------- predict
def test_predict_shapes(trained_model, obs: np.ndarray) -> None:
    action, state = trained_model.predict(obs)
    assert np.ndim(action) == 0 and int(action) in (0, 1)
    assert trained_model.action_space.contains(int(action))
    codes, steps = state
    assert codes.shape == (1, 3, 2) and codes.dtype == np.float32
    assert steps.shape == (1,) and steps[0] == 1
    batch = np.stack([obs, -obs, 2 * obs, 0 * obs])
    actions, (codes, steps) = trained_model.predict(batch)
    assert actions.shape == (4,)
    assert codes.shape == (4, 3, 2) and steps.tolist() == [1, 1, 1, 1]
    actions, (codes, steps) = trained_model.predict(batch, state=(codes, steps))
    assert steps.tolist() == [2, 2, 2, 2]
    for level in (1, 2, 3):
        action, (codes, steps) = trained_model.predict(obs, level=level)
        assert np.ndim(action) == 0
        assert codes.shape == (1, level, 2)
        actions, (codes, _) = trained_model.predict(batch, level=level, skill=np.zeros(2))
        assert actions.shape == (4,) and codes.shape == (4, level, 2)


def test_predict_rejects_bad_inputs(trained_model, obs: np.ndarray) -> None:
    for level in (0, 4):
        with pytest.raises(ValueError, match=re.escape("level must be an integer in [1, 3]")):
            trained_model.predict(obs, level=level)
    with pytest.raises(ValueError, match="observation must have shape"):
        trained_model.predict(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="skill must have shape"):
        trained_model.predict(obs, skill=np.zeros(3))
    with pytest.raises(ValueError, match="skill contains NaN"):
        trained_model.predict(obs, skill=np.array([np.nan, 0.0]))
    _, state = trained_model.predict(obs, level=3)
    with pytest.raises(ValueError, match="state does not match a level-2 skill"):
        trained_model.predict(obs, state=state, level=2)
    with pytest.raises(ValueError, match=r"\(obs, info\) tuple"):
        trained_model.predict((obs, {}))
    batch = np.zeros((3, 4), dtype=np.float32)
    batch[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"observation contains NaN or inf \(env rows \[1\]\)"):
        trained_model.predict(batch)
    with pytest.raises(ValueError, match="observation contains NaN or inf"):
        trained_model.predict(np.array([0.0, np.inf, 0.0, 0.0], dtype=np.float32))


@pytest.fixture(scope="module")
def switching_model():
    """An untrained tiny model whose primitive policy is sign(z1[0]) (action 0 if > 0, else 1).

    Its actions then change only where a sub-skill is re-selected, which makes the re-selection
    schedule visible in the action sequence (the quick-trained model pushes one way all the time).
    """
    model = tiny_model()
    with torch.no_grad():
        decoder = model.hierarchy.levels[0].decoder
        for module in [*decoder.trunk, decoder.head]:
            if isinstance(module, torch.nn.Linear):
                module.weight.zero_()
                module.bias.zero_()
        n_obs = len(model.hierarchy.obs_indices)
        decoder.trunk[0].weight[0, n_obs] = 1.0
        decoder.trunk[0].weight[1, n_obs] = -1.0
        for k in (2, 4):
            decoder.trunk[k].weight[0, 0] = decoder.trunk[k].weight[1, 1] = 1.0
        decoder.head.weight[0, 0] = decoder.head.weight[1, 1] = 1.0
        for level in (2, 3):  # code decoders that react strongly to the state
            model.hierarchy.levels[level - 1].decoder.trunk[0].weight.mul_(5.0)
    return model


def _follow_env(model, env: CartPoleModEnv, start: np.ndarray, z: np.ndarray, level: int, n: int):
    """predict() step by step on ``env`` from ``start``: actions and the codes in force at each step."""
    env.reset(seed=0)
    observation = env.set_state(start)
    state = None
    actions, codes = [], []
    for _ in range(n):
        action, state = model.predict(observation, state=state, skill=z, level=level, deterministic=True)
        actions.append(int(action))
        codes.append(state[0][0].copy())  # (level, latent): the codes used for this action
        observation, _, terminated, _, _ = env.step(action)
        assert not terminated
    return np.array(actions), np.stack(codes)


@pytest.mark.parametrize("which", ["trained", "switching"])
@pytest.mark.parametrize(("level", "n_top_steps"), [(2, 15), (3, 3)])
def test_predict_reproduces_training_rollouts(
    request: pytest.FixtureRequest, which: str, level: int, n_top_steps: int
) -> None:
    n = 100
    model = request.getfixturevalue(f"{which}_model")
    batch_env = BatchCartPoleMod(1, seed=7, **WIDE)
    batch_env.reset()
    start = batch_env.get_state()  # (1, 4): any start state, used by both
    for z in (np.array([0.3, -0.8], dtype=np.float32), np.array([0.8, -0.2], dtype=np.float32)):
        batch, codes_seen = rollout(
            model.hierarchy,
            level,
            torch.from_numpy(z[None]),
            batch_env,
            n_top_steps=n_top_steps,
            start_states=start,
            record_codes=True,
        )
        assert int(batch.lengths[0]) >= n
        expected = batch.actions[0, :n].numpy()
        actions, codes = _follow_env(model, CartPoleModEnv(**WIDE), start[0], z, level, n)
        np.testing.assert_array_equal(actions, expected)
        for lv in range(1, level):  # the sub-skill codes in force at every step are the rollout's
            np.testing.assert_array_equal(codes[:, lv - 1], codes_seen[lv][0, :n].numpy())
        np.testing.assert_array_equal(codes[:, level - 1], np.broadcast_to(z, (n, 2)))
        # sub-skills are re-selected only every sub_skill_period(lv) steps (7, then 49)
        for lv in range(2, level + 1):
            period = model.hierarchy.sub_skill_period(lv)
            sub = codes[:, lv - 2]
            changed = np.flatnonzero(np.any(sub[1:] != sub[:-1], axis=1)) + 1
            assert all(t % period == 0 for t in changed), (lv, changed)
            if which == "switching":
                assert len(changed) > 0
        if which == "switching":
            switches = np.flatnonzero(actions[1:] != actions[:-1]) + 1
            assert len(switches) >= 2, "the skill should switch actions"
            assert all(t % model.hierarchy.sub_skill_period(2) == 0 for t in switches), switches


def test_batched_predict_matches_batched_rollout(switching_model) -> None:
    n, level, n_envs = 60, 2, 3
    model = switching_model
    batch_env = BatchCartPoleMod(n_envs, seed=11, **WIDE)
    batch_env.reset()
    start = batch_env.get_state()
    z = np.array([[0.3, -0.8], [-1.2, 0.5], [0.0, 1.5]], dtype=np.float32)
    batch, _ = rollout(model.hierarchy, level, torch.from_numpy(z), batch_env, n_top_steps=10, start_states=start)
    env = BatchCartPoleMod(n_envs, **WIDE)
    observation = env.set_state(start)
    state = None
    actions = []
    for _ in range(n):
        action, state = model.predict(observation, state=state, skill=z, level=level)
        assert action.shape == (n_envs,)
        actions.append(action)
        observation, _ = env.step(action)
    actions = np.stack(actions, axis=1)
    np.testing.assert_array_equal(actions, batch.actions[:, :n].numpy())
    assert len(np.unique(actions)) == 2


def test_episode_start_resets_the_state(trained_model, obs: np.ndarray) -> None:
    np.random.seed(0)
    state = None
    for _ in range(5):
        _, state = trained_model.predict(obs, state=state)
    codes, steps = state
    assert steps.tolist() == [5]
    _, (same_codes, same_steps) = trained_model.predict(obs, state=state, episode_start=np.array([False]))
    assert same_steps.tolist() == [6]
    np.testing.assert_array_equal(same_codes[:, 2], codes[:, 2])
    _, (new_codes, new_steps) = trained_model.predict(obs, state=state, episode_start=np.array([True]))
    assert new_steps.tolist() == [1]  # restarted, then one step taken
    assert not np.array_equal(new_codes[:, 2], codes[:, 2])  # a new prior skill
    z = np.array([0.5, 0.5], dtype=np.float32)
    _, (given, given_steps) = trained_model.predict(obs, state=state, episode_start=np.array([True]), skill=z)
    assert given_steps.tolist() == [1]
    np.testing.assert_array_equal(given[0, 2], z)
    # batched: only the flagged env restarts
    batch = np.stack([obs, obs])
    _, two = trained_model.predict(batch)
    _, two = trained_model.predict(batch, state=two)
    _, (after, after_steps) = trained_model.predict(batch, state=two, episode_start=np.array([True, False]))
    assert after_steps.tolist() == [1, 3]
    np.testing.assert_array_equal(after[1, 2], two[0][1, 2])


def test_prior_skills_vary_without_a_skill(trained_model, obs: np.ndarray) -> None:
    np.random.seed(1)
    tops = {tuple(trained_model.predict(obs)[1][0][0, 2].tolist()) for _ in range(5)}
    assert len(tops) == 5


def _sampled_actions(model, seed: int, deterministic: bool, n: int = 40) -> list[int]:
    torch.manual_seed(seed)
    env = CartPoleModEnv(**WIDE)
    observation, _ = env.reset(seed=0)
    state = None
    out = []
    for _ in range(n):
        action, state = model.predict(
            observation, state=state, skill=np.array([0.2, -0.4]), level=2, deterministic=deterministic
        )
        out.append(int(action))
        observation, *_ = env.step(action)
    return out


def test_stochastic_predict(switching_model) -> None:
    sampled = [_sampled_actions(switching_model, seed, deterministic=False) for seed in range(4)]
    assert len({tuple(s) for s in sampled}) > 1, "sampled actions should vary across seeds"
    assert _sampled_actions(switching_model, 0, deterministic=False) == sampled[0]
    greedy = [_sampled_actions(switching_model, seed, deterministic=True) for seed in range(2)]
    assert greedy[0] == greedy[1]


def test_evaluate_policy(trained_model) -> None:
    env = Monitor(gym.make("CartPole-mod"))
    mean, std = evaluate_policy(trained_model, env, n_eval_episodes=2)
    assert mean >= 1.0 and std >= 0.0
    rewards, lengths = evaluate_policy(trained_model, env, n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == len(lengths) == 2


# ---------------------------------------------------------------------------------------------- bad input
class DictObsEnv(gym.Env):
    observation_space = spaces.Dict({"position": spaces.Box(-1.0, 1.0, (2,), np.float32)})
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return {"position": np.zeros(2, np.float32)}, {}

    def step(self, action):
        return {"position": np.zeros(2, np.float32)}, 0.0, True, False, {}


def test_non_discrete_action_space() -> None:
    env = gym.make("CartPole-v1")
    env.action_space = gym.spaces.MultiDiscrete([2, 2])
    with pytest.raises(ValueError, match="needs a Discrete or Box action space"):
        tiny_model(env)


@pytest.mark.parametrize("make", [lambda: "FrozenLake-v1", lambda: gym.make("FrozenLake-v1"), DictObsEnv])
def test_non_box_observation_space(make) -> None:
    with pytest.raises(ValueError, match="needs a flat Box observation space"):
        tiny_model(make())


def test_unknown_env_id() -> None:
    with pytest.raises(ValueError, match="unknown env id 'NoSuchEnv-v0'"):
        tiny_model("NoSuchEnv-v0")


def _phase(**kw) -> dict:
    return {"level": 1, "iterations": 1, "annealed_iterations": 0, **kw}


@pytest.mark.parametrize(
    ("schedule", "error", "match"),
    [
        ("fast", ValueError, "unknown schedule 'fast'"),
        ([], ValueError, "the schedule is empty"),
        ([_phase(epochs=3)], ValueError, r"schedule phase 0: unknown fields \['epochs'\]"),
        ([_phase(), _phase(level=4)], ValueError, re.escape("schedule phase 1: level must be in [1, 3], got 4")),
        ([_phase(level=2)], ValueError, "trains level 2 before level"),
        ([_phase(iterations=0)], ValueError, "iterations must be a positive integer"),
        ([_phase(), _phase(bootstrap=3)], ValueError, "bootstraps on level 3, which is not trained"),
        ([_phase(), "level 2"], TypeError, "schedule phase 1 must be a Phase or a dict"),
        (5, TypeError, "schedule must be a name, a ScheduleConfig or a list of phases"),
    ],
)
def test_malformed_schedule(schedule, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        HLSL("CartPole-mod", schedule=schedule)


def _poison_after(monkeypatch: pytest.MonkeyPatch, n_iterations: int) -> RecorderCallback:
    """Make the loss NaN from iteration ``n_iterations + 1`` on; the recorder arms the fault."""
    armed = {"on": False}
    original = vae_module.elbo_terms

    def elbo_terms(hierarchy, level, batch, eps, *args, **kwargs):
        if armed["on"]:
            eps = eps * float("nan")
        return original(hierarchy, level, batch, eps, *args, **kwargs)

    monkeypatch.setattr(vae_module, "elbo_terms", elbo_terms)

    def arm(call: int) -> None:
        armed["on"] = call >= n_iterations

    return RecorderCallback(after_step=arm)


def test_nan_loss_rolls_back(monkeypatch: pytest.MonkeyPatch, tmp_path, trained_weights) -> None:
    recorder = _poison_after(monkeypatch, 2)
    model = tiny_model(checkpoint_dir=tmp_path)
    with pytest.raises(TrainingDivergedError, match="rolled back to the last completed iteration") as info:
        model.learn(callback=recorder)
    assert "last_good.zip" in str(info.value)
    assert isinstance(info.value.__cause__, vae_module.NonFiniteLossError)
    assert recorder.n_calls == 2
    # rolled back to the end of iteration 2: weights, schedule position and step counter
    assert_same_weights(policy_weights(model), recorder.weights[-1])
    assert position(model) == recorder.positions[-1]
    assert model.num_timesteps == recorder.timesteps[-1]
    last_good = HLSL.load(tmp_path / "last_good.zip")
    assert_same_weights(policy_weights(last_good), recorder.weights[-1])
    assert position(last_good) == recorder.positions[-1]
    # the rollback is a proper safe point: with the fault gone, training ends as an uninterrupted run
    monkeypatch.undo()
    model.learn(reset_num_timesteps=False)
    assert_same_weights(policy_weights(model), trained_weights)


def test_nan_loss_without_checkpoint_dir(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)
    recorder = _poison_after(monkeypatch, 1)
    model = tiny_model()
    with pytest.raises(TrainingDivergedError, match="try a lower learning_rate"):
        model.learn(callback=recorder)
    assert_same_weights(policy_weights(model), recorder.weights[-1])
    assert list(tmp_path.iterdir()) == []  # nothing saved without a checkpoint_dir


@pytest.mark.slow
def test_other_gymnasium_env_trains_with_the_generic_adaptor() -> None:
    """Any Discrete/Box env works: Acrobot through GymBatchEnv (no state access, so no travel metrics)."""
    model = HLSL(
        "Acrobot-v1", schedule="quick", grid_points_per_dim=2, primitive_random_sequences=8, bootstrap_buffer=40, seed=0
    )
    assert model.policy.hierarchy.obs_indices == tuple(range(6))
    model.learn()
    assert model.trainer.done and model.num_timesteps > 0
    action, _ = model.predict(model.observation_space.sample())
    assert model.action_space.contains(int(action))


def test_zero_budget_trains_nothing() -> None:
    """As in SB3: learn(total_timesteps=0) samples and trains nothing."""
    model = tiny_model()
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=0)
    assert model.num_timesteps == 0 and model.trainer.phase_index == 0 and model.trainer.iteration == 0
    assert all(torch.equal(before[k], v) for k, v in model.policy.state_dict().items())


@pytest.mark.parametrize(
    ("observation_space", "action_space", "needle"),
    [
        (gym.spaces.Box(-1, 1, (4,)), gym.spaces.MultiDiscrete([2, 3]), r"got MultiDiscrete.*one Discrete index"),
        (gym.spaces.Box(-1, 1, (4,)), gym.spaces.MultiBinary(3), r"got MultiBinary.*one Discrete index"),
        (gym.spaces.Box(-1, 1, (4,)), gym.spaces.Box(-np.inf, np.inf, (2,)), r"infinite bounds.*TransformAction"),
        (gym.spaces.Box(-1, 1, (4,)), gym.spaces.Box(-1, 1, (2, 2)), r"got shape \(2, 2\).*Flatten the actions"),
        (gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (2,))}), gym.spaces.Discrete(2), r"a Dict space.*Flatten"),
        (gym.spaces.Box(0, 255, (64, 64, 3)), gym.spaces.Discrete(2), r"got shape \(64, 64, 3\) \(an image"),
        (gym.spaces.Discrete(5), gym.spaces.Discrete(2), r"flat Box observation space, got Discrete\(5\)"),
    ],
)
def test_every_unsupported_space_is_one_clear_error(observation_space, action_space, needle) -> None:
    from sb3_hlsl.hlsl.checks import check_spaces

    with pytest.raises(ValueError, match=needle) as caught:
        check_spaces(observation_space, action_space)
    assert "HLSL supports a Discrete or a bounded 1-D Box action space and a flat (1-D) Box observation space" in str(
        caught.value)
    check_spaces(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-2, 2, (1,)))  # Pendulum's spaces are supported

"""HLSL end to end on Box-action envs: train, act in the box, save and load, chain skills through the wrapper."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import policy_weights, tiny_model
from stable_baselines3.common.callbacks import BaseCallback

from sb3_hlsl import HLSL, SkillWrapper


@pytest.fixture(scope="module")
def pendulum_model() -> HLSL:
    return tiny_model("Pendulum-v1").learn()


def test_hlsl_trains_every_level_on_pendulum(pendulum_model: HLSL) -> None:
    model = pendulum_model
    assert model.hierarchy.continuous and model.trainer.done and model.num_timesteps > 0
    assert all(torch.isfinite(p).all() for p in model.policy.parameters())
    std = model.hierarchy.primitive_log_std().exp()
    assert (std >= 0.05).all() and (std <= 1.0).all()


def test_predict_acts_inside_the_box_and_the_mean_is_deterministic(pendulum_model: HLSL) -> None:
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    for level in (1, 2, 3):
        action, _ = pendulum_model.predict(obs, level=level, skill=[0.5, -0.5])
        again, _ = pendulum_model.predict(obs, level=level, skill=[0.5, -0.5])
        assert action.shape == (1,) and action.dtype == np.float32 and env.action_space.contains(action)
        np.testing.assert_array_equal(action, again)
    batch = np.stack([obs, obs, obs])
    actions, _ = pendulum_model.predict(batch, deterministic=False)
    assert actions.shape == (3, 1) and (np.abs(actions) <= 2.0).all()


def test_a_saved_pendulum_model_acts_the_same_after_loading(pendulum_model: HLSL, tmp_path) -> None:
    pendulum_model.save(tmp_path / "pendulum.zip")
    loaded = HLSL.load(tmp_path / "pendulum.zip")
    assert loaded.hierarchy.continuous and loaded.action_space == pendulum_model.action_space
    a, b = policy_weights(loaded), policy_weights(pendulum_model)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    obs = np.array([1.0, 0.0, 0.5], dtype=np.float32)
    expected = pendulum_model.predict(obs, skill=[1.0, 0.0])[0]
    np.testing.assert_array_equal(loaded.predict(obs, skill=[1.0, 0.0])[0], expected)


def test_the_skill_wrapper_chains_box_skills_on_pendulum(pendulum_model: HLSL) -> None:
    env = SkillWrapper(gym.make("Pendulum-v1"), pendulum_model, level=2)
    obs, _ = env.reset(seed=0)
    assert env.action_space.shape == (2,)
    total_steps = 0
    for _ in range(3):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        total_steps += info["skill_steps"]
        assert np.isfinite(reward) and obs.shape == (3,)
    assert total_steps == 3 * 49


def test_hlsl_trains_on_mountain_car_continuous() -> None:
    model = tiny_model("MountainCarContinuous-v0").learn()
    assert model.hierarchy.continuous and model.trainer.done
    action, _ = model.predict(np.array([-0.5, 0.0], dtype=np.float32), level=3)
    assert action.shape == (1,) and -1.0 <= float(action[0]) <= 1.0


def test_the_report_measures_on_the_env_the_model_was_trained_on(pendulum_model: HLSL, tmp_path) -> None:
    """A bare zip (no run.json) knows its env: ``sb3-hlsl report`` needs no --env."""
    import json

    from sb3_hlsl.cli import main

    pendulum_model.save(tmp_path / "pendulum.zip")
    assert HLSL.load(tmp_path / "pendulum.zip").train_env_id == "Pendulum-v1"
    assert main(["report", str(tmp_path / "pendulum.zip"), "--no-images", "--grid", "3"]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["env"] == "Pendulum-v1" and "coverage" not in metrics["level_1"]  # Pendulum has no position


class _KeptCounter(BaseCallback):
    """Per level >= 2 iteration: (argmax rows kept, rows sampled in the argmax sets) from the records."""

    def __init__(self) -> None:
        super().__init__()
        self.kept: list[float] = []

    def _on_step(self) -> bool:
        record = self.locals["record"]
        if record.phase.level >= 2:
            self.kept.append(record.kept["argmax"])
        return True


def test_box_actions_split_length_ties_where_every_rollout_lasts_the_horizon() -> None:
    """Pendulum never ends early: "keep" (the reference) trains on every argmax trajectory, "split" on the top half."""
    counts = {}
    for ties in ("keep", None):  # None: the default, "split" for a Box action space
        counter = _KeptCounter()
        model = tiny_model("Pendulum-v1", length_ties=ties).learn(callback=counter)
        counts[ties] = (counter.kept, model.trainer.gradient_steps)
    (keep_kept, keep_steps), (split_kept, split_steps) = counts["keep"], counts[None]
    assert len(keep_kept) == len(split_kept) > 0
    assert all(s < k for s, k in zip(split_kept, keep_kept, strict=True))
    assert split_steps < keep_steps


@pytest.mark.parametrize(
    ("env", "setting", "held"),
    [
        ("MountainCarContinuous-v0", None, True),
        ("MountainCarContinuous-v0", "uniform", False),
        ("CartPole-mod", None, False),
    ],
)
def test_the_first_primitive_data_hold_their_random_actions_on_box_envs_by_default(
    monkeypatch, env, setting, held
) -> None:
    import sb3_hlsl.training.trainer as trainer_mod

    real, seen = trainer_mod.random_action_pairs, []

    def recording(ctx, n_sequences, n_pairs, held=False):
        batch, steps = real(ctx, n_sequences, n_pairs, held=held)
        seen.append(batch.actions)
        return batch, steps

    monkeypatch.setattr(trainer_mod, "random_action_pairs", recording)
    tiny_model(env, random_actions=setting).learn(total_timesteps=1)  # stops after the first iteration
    (actions,) = seen  # (sequences, pairs[, A])
    constant = (actions == actions[:, :1]).reshape(actions.shape[0], -1).all(dim=1)
    assert bool(constant.all()) is held and (held or not constant.any())

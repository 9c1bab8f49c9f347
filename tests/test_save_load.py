"""Save / load in SB3's zip format, exact resumption, checkpoints and interrupts (mirrors sb3-contrib's
tests/test_save_load.py)."""

from __future__ import annotations

import io
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3.common.base_class as sb3_base_class
import torch
from conftest import (
    MULTI_ITERATION_SCHEDULE,
    QUICK_ITERATIONS,
    RecorderCallback,
    assert_same_weights,
    policy_weights,
    position,
    tiny_model,
)
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CheckpointCallback

from sb3_hlsl import HLSL, CartPoleModEnv


def _actions(model, level: int, skill: np.ndarray | None, n: int = 30, deterministic: bool = True) -> list[int]:
    """Actions of ``n`` predict calls following a CartPole-mod env from a fixed start."""
    env = CartPoleModEnv(theta_threshold_radians=1e6, x_threshold=1e9)
    observation, _ = env.reset(seed=3)
    state = None
    out = []
    for _ in range(n):
        action, state = model.predict(observation, state=state, skill=skill, level=level, deterministic=deterministic)
        out.append(int(action))
        observation, *_ = env.step(action)
    return out


def _normalised(settings: dict) -> dict:
    """Settings with sequences as tuples (SB3's JSON ``data`` turns tuples into lists)."""
    return {k: tuple(v) if isinstance(v, list | tuple) else v for k, v in settings.items()}


def _continue(path, **kwargs) -> HLSL:
    model = HLSL.load(path, env=gym.make("CartPole-mod"), **kwargs)
    return model


# ---------------------------------------------------------------------------------------------- round trip
def test_save_load_round_trip(trained_model, tmp_path) -> None:
    path = tmp_path / "model.zip"
    trained_model.save(path)
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
    assert {"data", "policy.pth", "trainer.pth", "pytorch_variables.pth", "_stable_baselines3_version"} <= names
    loaded = HLSL.load(path)  # no env needed for predict
    assert loaded.env is None
    assert_same_weights(policy_weights(loaded), policy_weights(trained_model))
    assert position(loaded) == position(trained_model)
    assert loaded.num_timesteps == trained_model.num_timesteps
    assert loaded.schedule == trained_model.schedule
    assert _normalised(loaded.settings_kwargs) == _normalised(trained_model.settings_kwargs)
    assert loaded.policy.obs_indices == (1, 2, 3)
    assert loaded.seed == 0
    z = np.array([0.4, -0.3], dtype=np.float32)
    for level in (1, 2, 3):
        assert _actions(loaded, level, z) == _actions(trained_model, level, z)
    np.random.seed(5)
    prior = _actions(trained_model, 3, None)
    np.random.seed(5)
    assert _actions(loaded, 3, None) == prior  # same prior draws -> same skill
    torch.manual_seed(2)
    sampled = _actions(trained_model, 2, z, deterministic=False)
    torch.manual_seed(2)
    assert _actions(loaded, 2, z, deterministic=False) == sampled


def test_load_restores_hyperparameters(tmp_path) -> None:
    schedule = [
        {"level": 1, "iterations": 2, "annealed_iterations": 1},
        {"level": 2, "iterations": 1, "annealed_iterations": 0, "const_epochs": 2},
    ]
    model = tiny_model(
        n_levels=2,
        latent_dim=3,
        encoder_hidden=6,
        decoder_hidden=16,
        decoder_layers=2,
        chunk_length=5,
        n_chunks=4,
        schedule=schedule,
        learning_rate=1e-3,
        batch_size=4,
        seed=9,
    )
    model.save(tmp_path / "model")  # ".zip" is appended
    assert (tmp_path / "model.zip").exists()
    loaded = HLSL.load(tmp_path / "model")
    assert loaded.n_levels == 2
    assert loaded.hierarchy.config == model.hierarchy.config
    assert loaded.hierarchy.latent_dim == 3
    assert loaded.schedule == model.schedule
    assert _normalised(loaded.settings_kwargs) == _normalised(model.settings_kwargs)
    assert loaded.seed == 9
    assert_same_weights(policy_weights(loaded), policy_weights(model))
    _, (codes, steps) = loaded.predict(np.zeros(4, dtype=np.float32))
    assert codes.shape == (1, 2, 3) and steps.shape == (1,)


def test_loaded_settings_equal_saved(tmp_path) -> None:
    model = tiny_model()
    model.save(tmp_path / "model.zip")
    loaded = HLSL.load(tmp_path / "model.zip")
    assert loaded.settings_kwargs == model.settings_kwargs
    assert loaded.trainer.settings == model.trainer.settings
    hash(loaded.trainer.settings)


def test_save_load_bytesio(trained_model) -> None:
    buffer = io.BytesIO()
    trained_model.save(buffer)
    buffer.seek(0)
    loaded = HLSL.load(buffer)
    assert_same_weights(policy_weights(loaded), policy_weights(trained_model))


def test_learn_without_env_is_a_clear_error(trained_model, tmp_path) -> None:
    trained_model.save(tmp_path / "model.zip")
    loaded = HLSL.load(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=r"has no env: pass one to HLSL\.load"):
        loaded.learn()


def test_set_env_after_load(tmp_path) -> None:
    model = tiny_model()
    model.learn(total_timesteps=1)
    model.save(tmp_path / "model.zip")
    loaded = HLSL.load(tmp_path / "model.zip")
    loaded.set_env(gym.make("CartPole-mod"))
    loaded.learn(total_timesteps=1, reset_num_timesteps=False)
    assert position(loaded)[:2] == (2, 0)
    with pytest.raises(ValueError, match="spaces do not match"):
        loaded.set_env(gym.make("Pendulum-v1"))


def test_load_with_mismatched_env_fails(trained_model, tmp_path) -> None:
    trained_model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        HLSL.load(tmp_path / "model.zip", env=gym.make("Acrobot-v1"))


# ---------------------------------------------------------------------------------------------- resuming
@pytest.mark.slow  # its first stop is one of test_save_load_at_every_safe_point_is_exact's
def test_budgeted_learn_save_load_continue_is_exact(trained_model, trained_weights, tmp_path) -> None:
    model = tiny_model()
    model.learn(total_timesteps=1)
    model.save(tmp_path / "model.zip")
    resumed = _continue(tmp_path / "model.zip")
    assert position(resumed) == position(model)
    assert resumed.num_timesteps == model.num_timesteps
    resumed.learn(reset_num_timesteps=False)
    assert_same_weights(policy_weights(resumed), trained_weights)
    assert position(resumed) == position(trained_model)
    assert resumed.num_timesteps == trained_model.num_timesteps


def test_save_load_at_every_safe_point_is_exact(trained_model, trained_weights, tmp_path) -> None:
    """Stop, save and reload after every iteration of the quick schedule: the end result is the same."""
    path = tmp_path / "model.zip"
    tiny_model().learn(total_timesteps=1).save(path)
    for _ in range(QUICK_ITERATIONS - 1):
        model = _continue(path)
        model.learn(total_timesteps=1, reset_num_timesteps=False)
        model.save(path)
    final = HLSL.load(path)
    assert final.trainer.done
    assert_same_weights(policy_weights(final), trained_weights)
    assert position(final) == position(trained_model)


@pytest.mark.parametrize(
    "stop_after",
    [
        pytest.param(1, marks=pytest.mark.slow),  # inside the level-1 phase (pending data saved)
        pytest.param(2, marks=pytest.mark.slow),  # at the phase boundary
        3,  # inside the level-2 phase: the next selection reuses the saved diagnostics rollouts
        pytest.param(4, marks=pytest.mark.slow),
    ],
)
def test_resume_inside_multi_iteration_phases_is_exact(multi_iteration_reference, tmp_path, stop_after: int) -> None:
    reference_weights, reference_position = multi_iteration_reference
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE)
    model.learn(callback=RecorderCallback(stop_after=stop_after))
    model.save(tmp_path / "model.zip")
    resumed = _continue(tmp_path / "model.zip")
    resumed.learn(reset_num_timesteps=False)
    assert position(resumed) == reference_position
    assert_same_weights(policy_weights(resumed), reference_weights)


def _saved_trainer_state(path) -> dict:
    with zipfile.ZipFile(path) as archive:
        return torch.load(io.BytesIO(archive.read("trainer.pth")), weights_only=True)


def test_only_a_phase_in_progress_saves_its_rollouts(tmp_path) -> None:
    """The diagnostics rollouts a level phase reuses are saved inside the phase and nowhere else.

    Each phase starts by dropping them, so at a phase boundary (the final model, every phase
    checkpoint) they are dead weight: 6 of a default model's 6.6 MB before they were dropped.
    """
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE)
    model.learn(callback=RecorderCallback(stop_after=3))  # inside the level-2 phase
    model.save(tmp_path / "inside.zip")
    assert _saved_trainer_state(tmp_path / "inside.zip")["reset_batch"] is not None
    model.learn(reset_num_timesteps=False)
    assert model.trainer.done
    model.save(tmp_path / "final.zip")
    assert _saved_trainer_state(tmp_path / "final.zip")["reset_batch"] is None
    # a zip of a finished run from before: its dead rollouts are dropped on load, so a re-save is small
    state = model.trainer.state_dict()
    state["reset_batch"] = _saved_trainer_state(tmp_path / "inside.zip")["reset_batch"]
    model.trainer.load_state_dict(state)
    assert model.trainer.state_dict()["reset_batch"] is None


@pytest.mark.slow  # the stop point of test_resume_inside_multi_iteration_phases_is_exact[3]
def test_in_memory_continuation_inside_a_phase_is_exact(multi_iteration_reference) -> None:
    """Without save/load the same stop point (level-2 phase, iteration 1) resumes exactly."""
    reference_weights, reference_position = multi_iteration_reference
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE)
    model.learn(callback=RecorderCallback(stop_after=3))
    model.learn(reset_num_timesteps=False)
    assert position(model) == reference_position
    assert_same_weights(policy_weights(model), reference_weights)


# ---------------------------------------------------------------------------------------------- set_parameters
def test_set_parameters(trained_model, tmp_path) -> None:
    """sb3-contrib's test_save_load parameter checks."""
    model = tiny_model()
    params = trained_model.get_parameters()
    assert set(params) == {"policy", "trainer"}
    model.set_parameters(params, exact_match=True)
    assert_same_weights(policy_weights(model), policy_weights(trained_model))
    assert position(model) == position(trained_model)
    # a missing object name
    missing = {"policy": params["policy"]}
    with pytest.raises(ValueError, match="Names of parameters do not match"):
        model.set_parameters(missing, exact_match=True)
    # an unknown object name
    invalid = {**params, "not_a_module": {}}
    with pytest.raises(ValueError, match="invalid object name"):
        model.set_parameters(invalid, exact_match=False)
    # a tensor name that does not exist in the policy
    bad_policy = {**params["policy"], "levels.9.weight": torch.zeros(1)}
    with pytest.raises(RuntimeError, match="Unexpected key"):
        model.set_parameters({**params, "policy": bad_policy}, exact_match=True)
    # a tensor of the wrong shape
    name = next(iter(params["policy"]))
    wrong_shape = {**params["policy"], name: torch.zeros(*params["policy"][name].shape, 2)}
    with pytest.raises(RuntimeError, match="size mismatch"):
        model.set_parameters({**params, "policy": wrong_shape}, exact_match=True)
    # from a zip file
    fresh = tiny_model(seed=1)
    trained_model.save(tmp_path / "trained.zip")
    fresh.set_parameters(str(tmp_path / "trained.zip"))
    assert_same_weights(policy_weights(fresh), policy_weights(trained_model))


# ---------------------------------------------------------------------------------------------- atomic saves
def test_save_overwrites_atomically(trained_model, tmp_path) -> None:
    path = tmp_path / "model.zip"
    untrained = tiny_model(seed=1)
    untrained.save(path)
    trained_model.save(path)  # replaces the file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temporary files left
    assert_same_weights(policy_weights(HLSL.load(path)), policy_weights(trained_model))


def test_failed_save_keeps_the_previous_file(trained_model, tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "model.zip"
    trained_model.save(path)
    before = path.read_bytes()

    def broken_save(save_path, data=None, params=None, pytorch_variables=None, verbose=0):
        with open(save_path, "wb") as f:
            f.write(b"half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(sb3_base_class, "save_to_zip_file", broken_save)
    with pytest.raises(OSError, match="disk full"):
        tiny_model(seed=1).save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]


# ---------------------------------------------------------------------------------------------- checkpoints
def test_checkpoint_dir(tmp_path) -> None:
    recorder = RecorderCallback()
    model = tiny_model(checkpoint_dir=tmp_path / "ckpt")
    model.learn(callback=recorder)
    folder = tmp_path / "ckpt"
    levels = [phase.level for phase in model.schedule]
    expected = [f"phase_{i:02d}_level{level}.zip" for i, level in enumerate(levels)]
    assert sorted(p.name for p in folder.iterdir()) == sorted([*expected, "latest.zip"])
    for i, name in enumerate(expected):  # one iteration per phase: phase i ends at call i + 1
        checkpoint = HLSL.load(folder / name)
        assert_same_weights(policy_weights(checkpoint), recorder.weights[i])
        assert position(checkpoint) == recorder.positions[i]
        assert checkpoint.num_timesteps == recorder.timesteps[i]
    latest = HLSL.load(folder / "latest.zip")
    assert_same_weights(policy_weights(latest), policy_weights(model))
    assert latest.trainer.done


@pytest.mark.slow  # test_checkpoint_dir checks the checkpoints, test_save_load_at_every_safe_point_is_exact the resume
def test_phase_checkpoint_resumes_exactly(trained_weights, tmp_path) -> None:
    tiny_model(checkpoint_dir=tmp_path).learn(total_timesteps=1)
    resumed = _continue(tmp_path / "phase_00_level1.zip", checkpoint_dir=None)
    resumed.learn(reset_num_timesteps=False)
    assert_same_weights(policy_weights(resumed), trained_weights)


def test_sb3_checkpoint_callback(trained_weights, tmp_path) -> None:
    callback = CheckpointCallback(save_freq=1, save_path=str(tmp_path), name_prefix="hlsl")
    model = tiny_model()
    model.learn(callback=callback)
    files = sorted(tmp_path.glob("hlsl_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    assert len(files) == QUICK_ITERATIONS
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    for path in files:
        checkpoint = HLSL.load(path)
        assert f"hlsl_{checkpoint.num_timesteps}_steps.zip" == path.name
        checkpoint.predict(np.zeros(4, dtype=np.float32))
    assert_same_weights(policy_weights(HLSL.load(files[-1])), trained_weights)


# ---------------------------------------------------------------------------------------------- interrupts
def test_keyboard_interrupt_from_callback(trained_weights, tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    def interrupt_at_third(n: int) -> None:
        if n == 3:
            raise KeyboardInterrupt

    recorder = RecorderCallback(after_step=interrupt_at_third)
    model = tiny_model(checkpoint_dir=tmp_path)
    with pytest.raises(KeyboardInterrupt):
        model.learn(callback=recorder)
    assert "interrupted" in capsys.readouterr().err
    path = tmp_path / "interrupted.zip"
    assert path.exists()
    # The callback runs after the iteration's safe point (its checkpoint and snapshot), so the model
    # and interrupted.zip are the state after the 3rd iteration, the one whose callback raised: never
    # older than the phase checkpoint latest.zip written just before.
    assert len(recorder.weights) == 3
    assert HLSL.load(tmp_path / "latest.zip").trainer.phase_index <= HLSL.load(path).trainer.phase_index
    assert_same_weights(policy_weights(model), recorder.weights[-1])
    assert position(model) == recorder.positions[-1]
    interrupted = HLSL.load(path)
    assert_same_weights(policy_weights(interrupted), recorder.weights[-1])
    assert position(interrupted) == recorder.positions[-1]
    assert interrupted.num_timesteps == recorder.timesteps[-1]
    resumed = _continue(path, checkpoint_dir=None)
    resumed.learn(reset_num_timesteps=False)
    assert_same_weights(policy_weights(resumed), trained_weights)


def test_keyboard_interrupt_in_an_iteration(trained_weights, tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # without checkpoint_dir the run is saved to the cwd
    recorder = RecorderCallback()
    model = tiny_model()
    original = model.trainer._train
    calls = {"n": 0}

    def train(*args, **kwargs):
        calls["n"] += 1
        stats = original(*args, **kwargs)
        if calls["n"] == 3:  # the 3rd iteration sampled and trained, then Ctrl-C: it must be rolled back
            raise KeyboardInterrupt
        return stats

    monkeypatch.setattr(model.trainer, "_train", train)
    with pytest.raises(KeyboardInterrupt):
        model.learn(callback=recorder)
    path = tmp_path / "hlsl_interrupted.zip"
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    assert recorder.n_calls == 2  # the 3rd iteration never reached its safe point
    interrupted = HLSL.load(path)
    assert_same_weights(policy_weights(interrupted), recorder.weights[1])
    assert position(interrupted) == recorder.positions[1]
    assert_same_weights(policy_weights(model), recorder.weights[1])
    monkeypatch.undo()
    resumed = _continue(path)
    resumed.learn(reset_num_timesteps=False)
    assert_same_weights(policy_weights(resumed), trained_weights)


# ---------------------------------------------------------------------------------------------- not HLSL zips
def test_load_rejects_other_files(tmp_path) -> None:
    ppo = PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, device="cpu")
    ppo.save(tmp_path / "ppo.zip")
    with pytest.raises(ValueError, match="is a Stable-Baselines3 zip but not an HLSL model"):
        HLSL.load(tmp_path / "ppo.zip")
    (tmp_path / "notes.txt").write_text("not a model")
    with pytest.raises(ValueError, match="is not a zip file"):
        HLSL.load(tmp_path / "notes.txt")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 model zip"):
        HLSL.load(tmp_path / "other.zip")
    with pytest.raises(FileNotFoundError, match="no HLSL model at"):
        HLSL.load(tmp_path / "missing.zip")
    with pytest.raises(FileNotFoundError, match="no HLSL model at"):
        HLSL.load(tmp_path / "missing")

"""TensorBoard output of HLSL.learn, read back from the event files."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
from conftest import MULTI_ITERATION_SCHEDULE, QUICK_ITERATIONS, RecorderCallback, tiny_model
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_hlsl import HLSL

GRADIENT_KEYS = ("elbo", "reconstruction", "kl", "beta", "grad_norm")
METRIC_KEYS = ("success_rate", "median_length", "mean_length", "travel_range", "travel_std")


def read_events(folder: Path) -> EventAccumulator:
    size_guidance = {
        "compressedHistograms": 0,
        "images": 0,
        "audio": 0,
        "scalars": 0,
        "histograms": 0,
        "tensors": 0,
    }
    accumulator = EventAccumulator(str(folder), size_guidance=size_guidance)
    accumulator.Reload()
    return accumulator


def run_folders(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.is_dir())


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("tb")
    recorder = RecorderCallback()
    model = tiny_model(tensorboard_log=str(root))
    model.learn(callback=recorder)
    assert run_folders(root) == ["HLSL_1"]
    return model, recorder, read_events(root / "HLSL_1")


@pytest.mark.slow  # the logged_run fixture: a quick run with the repertoire measured at every phase end
def test_scalar_tags(logged_run) -> None:
    _, _, events = logged_run
    scalars = set(events.Tags()["scalars"])
    expected = {"train/level", "train/phase", "train/iteration", "time/fps"}
    for level in (1, 2, 3):
        expected |= {f"train/level_{level}/{key}" for key in (*GRADIENT_KEYS, "loss")}
        expected |= {f"gradient_step/level_{level}/{key}" for key in GRADIENT_KEYS}
        expected |= {f"data/level_{level}/{key}" for key in ("n_selected", "epochs")}
        expected |= {f"metrics/level_{level}/{key}" for key in METRIC_KEYS}
    for level in (2, 3):
        expected |= {f"data/level_{level}/{key}" for key in ("argmax", "repulsion", "cutoff")}
    assert expected <= scalars, sorted(expected - scalars)
    assert "data/level_1/pairs" in scalars
    for level in (1, 2, 3):  # the repertoire, measured at every phase end
        expected |= {f"repertoire/level_{level}/{key}"
                     for key in ("n_eff", "n_eff_chance", "mu_var_0", "mu_var_1", "survival_reset", "consistency")}
    assert expected <= scalars, sorted(expected - scalars)
    # excluded from TensorBoard
    assert "time/total_timesteps" not in scalars and "train/n_updates" not in scalars


@pytest.mark.slow
def test_image_and_hparams_tags(logged_run) -> None:
    _, _, events = logged_run
    images = set(events.Tags()["images"])
    assert {f"latent_grid/level_{level}" for level in (1, 2, 3)} <= images
    image = events.Images("latent_grid/level_2")[-1]
    assert image.width > 0 and image.height > 0 and image.encoded_image_string[:4] == b"\x89PNG"
    hparams = events.PluginTagToContent("hparams")
    assert {"_hparams_/experiment", "_hparams_/session_start_info"} <= set(hparams)


@pytest.mark.slow
def test_x_axis_is_env_steps(logged_run) -> None:
    model, recorder, events = logged_run
    steps = [event.step for event in events.Scalars("train/level")]
    assert steps == recorder.timesteps  # one dump per iteration (log_interval=1) at num_timesteps
    assert steps[-1] == model.num_timesteps
    levels = [event.value for event in events.Scalars("train/level")]
    assert levels == [float(phase.level) for phase in model.schedule]


@pytest.mark.slow
def test_gradient_step_axis(logged_run) -> None:
    model, _, events = logged_run
    steps = sorted(event.step for level in (1, 2, 3) for event in events.Scalars(f"gradient_step/level_{level}/elbo"))
    assert steps == list(range(1, model.trainer.gradient_steps + 1))
    for level in (1, 2, 3):
        n = len(events.Scalars(f"gradient_step/level_{level}/elbo"))
        assert all(len(events.Scalars(f"gradient_step/level_{level}/{key}")) == n for key in GRADIENT_KEYS)
        betas = [event.value for event in events.Scalars(f"gradient_step/level_{level}/beta")]
        assert all(0.0 <= b <= 1.0 for b in betas)


@pytest.mark.slow  # four runs
def test_continued_learn_writes_to_the_same_run(tmp_path) -> None:
    model = tiny_model(tensorboard_log=str(tmp_path))
    model.learn(total_timesteps=1)
    first = model.num_timesteps
    model.learn(total_timesteps=1, reset_num_timesteps=False)
    assert run_folders(tmp_path) == ["HLSL_1"]
    steps = [event.step for event in read_events(tmp_path / "HLSL_1").Scalars("train/level")]
    assert steps == [first, model.num_timesteps]
    model.learn(total_timesteps=1)  # a new run
    assert run_folders(tmp_path) == ["HLSL_1", "HLSL_2"]
    model.learn(total_timesteps=1, tb_log_name="custom")
    assert run_folders(tmp_path) == ["HLSL_1", "HLSL_2", "custom_1"]


@pytest.mark.slow
def test_log_interval_and_no_gradient_steps(tmp_path) -> None:
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, tensorboard_log=str(tmp_path), log_gradient_steps=False)
    recorder = RecorderCallback()
    model.learn(log_interval=2, callback=recorder)
    assert recorder.n_calls == QUICK_ITERATIONS  # also 5 iterations
    events = read_events(tmp_path / "HLSL_1")
    scalars = set(events.Tags()["scalars"])
    assert not any(tag.startswith("gradient_step/") for tag in scalars)
    assert {"train/level_1/elbo", "train/level_2/elbo"} <= scalars
    # dumps after iterations 2 and 4, and at the end of the schedule
    steps = [event.step for event in events.Scalars("train/level")]
    assert steps == [recorder.timesteps[1], recorder.timesteps[3], recorder.timesteps[4]]


def test_learn_with_tensorboard_after_load(tmp_path) -> None:
    model = tiny_model()
    model.learn(total_timesteps=1)
    model.save(tmp_path / "model.zip")
    loaded = HLSL.load(tmp_path / "model.zip", env=gym.make("CartPole-mod"), tensorboard_log=str(tmp_path / "tb"))
    loaded.learn(total_timesteps=1, reset_num_timesteps=False)
    # SB3 names a continued run's folder after the latest one (HLSL_0 when there is none yet).
    (run_dir,) = sorted((tmp_path / "tb").glob("HLSL_*"))
    assert "train/level" in read_events(run_dir).Tags()["scalars"]


@pytest.mark.slow
def test_repertoire_logging_leaves_training_unchanged(logged_run, tmp_path) -> None:
    """It runs its own seeded envs and generators: the same seed trains the same weights without it."""
    from conftest import assert_same_weights, policy_weights

    model, _, _ = logged_run
    quiet = tiny_model(tensorboard_log=str(tmp_path), log_repertoire=False)
    quiet.learn()
    assert_same_weights(policy_weights(model), policy_weights(quiet))
    scalars = set(read_events(tmp_path / "HLSL_1").Tags()["scalars"])
    assert "metrics/level_3/success_rate" in scalars
    assert not any(tag.startswith("repertoire/") for tag in scalars)


def test_extension_scalars_reach_tensorboard(tmp_path) -> None:
    from sb3_hlsl.extensions import FreeBits

    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, tensorboard_log=str(tmp_path), log_repertoire=False,
                       extensions=[FreeBits(1.0)])
    model.learn()
    scalars = set(read_events(tmp_path / "HLSL_1").Tags()["scalars"])
    assert {"extensions/free_bits/floor", "extensions/free_bits/below_floor"} <= scalars
    assert "hparams" not in scalars


@pytest.mark.slow  # two quick runs and a planner per phase
def test_expressivity_is_logged_for_every_trained_level_and_leaves_training_unchanged(tmp_path) -> None:
    """issue 23's yardstick per phase: the planner's share on hold for levels 1 .. the highest trained so far."""
    from conftest import assert_same_weights, policy_weights

    model = tiny_model(tensorboard_log=str(tmp_path / "on"), log_repertoire=False, log_expressivity=["hold"])
    model.learn()
    events = read_events(tmp_path / "on" / "HLSL_1")
    scalars = set(events.Tags()["scalars"])
    assert {f"expressivity/level_{level}/hold" for level in (1, 2, 3)} <= scalars
    assert not any(tag.endswith("goto+10") for tag in scalars)  # only the tasks asked for
    # level 1 is measured after every phase (5), level 3 only after phases that trained it or came later
    assert len(events.Scalars("expressivity/level_1/hold")) == QUICK_ITERATIONS
    assert len(events.Scalars("expressivity/level_3/hold")) < QUICK_ITERATIONS
    assert all(0.0 <= e.value <= 2.0 for e in events.Scalars("expressivity/level_1/hold"))
    quiet = tiny_model(tensorboard_log=str(tmp_path / "off"), log_repertoire=False)
    quiet.learn()
    assert_same_weights(policy_weights(model), policy_weights(quiet))
    with pytest.raises(ValueError, match="log_expressivity takes True or a list"):
        tiny_model(log_expressivity=["hover"])

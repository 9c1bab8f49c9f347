"""The extension points: a new option is one class in one file, and the engine is not edited.

``SelectionTemperature`` and ``RejectLevel`` below are such options, defined here in the test file:
they plug in, change training, log, save their state and load back, with no change to the trainer.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import MULTI_ITERATION_SCHEDULE, assert_same_weights, policy_weights, tiny_model

from sb3_hlsl import HLSL
from sb3_hlsl.extensions import (
    EXTENSIONS,
    CompositionGuard,
    Extension,
    ExtensionError,
    FreeBits,
    extension_from_dict,
    extensions_from_config,
    register_extension,
)
from sb3_hlsl.runs.overrides import OverrideError, apply_overrides


@register_extension
@dataclass
class SelectionTemperature(Extension):
    """Flattens (temperature > 1) or sharpens the skill selection of levels >= ``from_level``."""

    name = "selection_temperature"

    temperature: float = 2.0
    from_level: int = 2
    selections: int = field(default=0, init=False, compare=False)

    def selection_log_weights(self, trainer, level, batch, log_weights: np.ndarray) -> np.ndarray:
        if level < self.from_level:
            return log_weights
        self.selections += 1
        return log_weights / self.temperature

    def on_iteration_end(self, trainer, phase, record) -> None:
        record.log(self.name, "selections", self.selections)

    def state_dict(self) -> dict[str, Any]:
        return {"selections": self.selections}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.selections = int(state.get("selections", 0))


@register_extension
@dataclass
class RejectLevel(Extension):
    """Rejects every iteration of one level: that level must come out of training as it went in."""

    name = "reject_level"

    level: int = 2

    def guards(self, trainer, phase) -> bool:
        return phase.level == self.level

    def accept(self, trainer, phase, record) -> bool:
        return False


def test_a_test_file_extension_changes_training_and_logs_without_touching_the_trainer():
    plain = policy_weights(tiny_model(schedule=MULTI_ITERATION_SCHEDULE).learn())
    neutral = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[SelectionTemperature(1.0)]).learn()
    assert_same_weights(policy_weights(neutral), plain)  # temperature 1 is the paper's selection, bit for bit
    records = []
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[SelectionTemperature(4.0)])
    model.trainer.run(_Collect(records))
    level2 = [k for k in plain if ".levels.1." in k]
    assert any(not torch.equal(plain[k], policy_weights(model)[k]) for k in level2)
    assert all(torch.equal(plain[k], policy_weights(model)[k]) for k in plain if ".levels.0." in k)
    # the level-2 phase selects in its iterations 1 and 2; every iteration logged the count
    assert [r.extension_scalars["selection_temperature/selections"] for r in records] == [0, 0, 0, 1, 2]
    assert model.extensions[0].selections == 2


class _Collect:
    def __init__(self, records: list) -> None:
        self.records = records

    def on_iteration_start(self) -> None: ...
    def on_env_steps(self, total: int) -> None: ...
    def on_gradient_step(self, level: int, scalars: dict) -> None: ...
    def stop_requested(self) -> bool:
        return False

    def on_iteration_end(self, record) -> None:
        self.records.append(record)


def test_a_rejected_iteration_is_undone_at_any_level():
    before = tiny_model(schedule=MULTI_ITERATION_SCHEDULE)
    start = policy_weights(before)
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[RejectLevel(2)]).learn()
    after = policy_weights(model)
    level2 = [k for k in start if ".levels.1." in k]
    assert level2 and all(torch.equal(start[k], after[k]) for k in level2)
    assert any(not torch.equal(start[k], after[k]) for k in start if ".levels.0." in k)


def test_an_undone_first_primitive_iteration_retrains_on_the_phases_first_data():
    """Regression: the first data of a primitive phase are made before the undo point, so undoing
    iteration 0 keeps them (it used to restore 'no data' and stop the next iteration with an assert)."""
    before = tiny_model(schedule=MULTI_ITERATION_SCHEDULE)
    start = policy_weights(before)
    records = []
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[RejectLevel(1)])
    model.trainer.run(_Collect(records))
    assert [r.undone for r in records] == [True, True, False, False, False]
    after = policy_weights(model)
    level1 = [k for k in start if ".levels.0." in k]
    assert level1 and all(torch.equal(start[k], after[k]) for k in level1)
    assert records[0].sampling_seconds > 0 and model.trainer.done


def test_extensions_are_saved_with_the_model_and_resume_with_their_state(tmp_path):
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[SelectionTemperature(4.0), FreeBits(0.5)])
    model.learn(total_timesteps=1)  # stops at the first safe point
    model.save(tmp_path / "mid.zip")
    loaded = HLSL.load(tmp_path / "mid.zip", env=gym.make("CartPole-mod"))
    assert loaded.extensions == [SelectionTemperature(4.0), FreeBits(0.5)]
    assert loaded.extensions_config == [{"name": "selection_temperature", "temperature": 4.0, "from_level": 2},
                                        {"name": "free_bits", "nats": 0.5, "top_level": None,
                                         "bottom_level": 2}]
    model.learn(reset_num_timesteps=False)
    loaded.learn(reset_num_timesteps=False)
    assert_same_weights(policy_weights(loaded), policy_weights(model))  # the resumed run is the same run
    assert loaded.extensions[0].selections == model.extensions[0].selections == 2


def test_an_unregistered_extension_in_a_zip_is_a_clear_error(tmp_path):
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[RejectLevel(2)])
    model.save(tmp_path / "m.zip")
    del EXTENSIONS["reject_level"]
    try:
        with pytest.raises(ExtensionError, match=r"unknown extension 'reject_level'.*must be imported"):
            HLSL.load(tmp_path / "m.zip")
    finally:
        register_extension(RejectLevel)


def test_extension_configs_and_their_errors():
    assert extension_from_dict({"name": "free_bits", "nats": 2.0}) == FreeBits(2.0)
    assert extensions_from_config([{"name": "composition_guard"}]) == [CompositionGuard(0.5)]
    with pytest.raises(ExtensionError, match=r"unknown extension 'free_bit' \(did you mean 'free_bits'\?\)"):
        extension_from_dict({"name": "free_bit"})
    fields = r"has no field\(s\) \['share'\]; its fields are \['nats', 'top_level', 'bottom_level'\]"
    with pytest.raises(ExtensionError, match=fields):
        extension_from_dict({"name": "free_bits", "share": 1})
    with pytest.raises(ExtensionError, match="free_bits given more than once"):
        HLSL("CartPole-mod", extensions=[FreeBits(1.0), FreeBits(2.0)])

    @dataclass
    class Unregistered(Extension):
        name = "unregistered"

    with pytest.raises(ExtensionError, match="not a registered extension"):
        HLSL("CartPole-mod", extensions=[Unregistered()])
    with pytest.raises(ExtensionError, match="must be a @dataclass"):
        register_extension(type("Plain", (Extension,), {"name": "plain"}))
    assert dataclasses.is_dataclass(SelectionTemperature)


def test_old_option_keywords_name_their_new_form():
    with pytest.raises(TypeError, match=r"'free_bits' moved: extensions=\[FreeBits\(nats\)\]"):
        HLSL("CartPole-mod", free_bits=1.0)
    with pytest.raises(TypeError, match=r"'n_cycles' moved: schedule=ScheduleConfig"):
        HLSL("CartPole-mod", n_cycles=2)
    with pytest.raises(TypeError, match=r"'diversity_weight' moved: extensions=\[Diversity\(weight\)\]"):
        HLSL("CartPole-mod", diversity_weight=1.0)
    with pytest.raises(TypeError, match="'late_repulsion' was removed: it measured harmful"):
        HLSL("CartPole-mod", late_repulsion=True)


def test_a_saved_settings_dict_with_old_options_becomes_extensions():
    from sb3_hlsl.extensions import split_legacy_settings

    fields, configs = split_legacy_settings({"batch_size": 4, "diversity_weight": 1.0, "free_bits": 0.0})
    assert fields == {"batch_size": 4}
    assert configs == [{"name": "diversity", "weight": 1.0}]  # free bits at 0 was off: no extension
    with pytest.warns(UserWarning, match="late_repulsion=True, an option since removed"):
        fields, configs = split_legacy_settings({"late_repulsion": True})
    assert fields == {} and configs == []


def test_set_reaches_settings_schedule_and_extensions_including_new_ones():
    kwargs = apply_overrides(
        {"n_levels": 3, "schedule": "default"},
        ["batch_size=16", "warmup_top_steps=[3, 5]", "schedule.n_cycles=2", "free_bits.nats=1.0",
         "free_bits.top_level=2", "selection_temperature.temperature=3"],
        ["composition_guard"],
    )
    assert kwargs == {
        "n_levels": 3, "batch_size": 16, "warmup_top_steps": [3, 5],
        "schedule": {"name": "default", "n_cycles": 2},
        "extensions": [{"name": "composition_guard"}, {"name": "free_bits", "nats": 1.0, "top_level": 2},
                       {"name": "selection_temperature", "temperature": 3}],
    }
    model = HLSL("CartPole-mod", **kwargs, _init_setup_model=False)
    assert len(model.schedule) == 19 - 2 * 3 and model.extensions_config[2]["temperature"] == 3
    for bad, message in [
        (["bach_size=4"], r"unknown setting \(did you mean 'batch_size'\?\)"),
        (["batch_size=0"], "batch_size must be a positive integer"),
        (["free_bits.nats=-1"], "FreeBits.nats must be > 0"),
        (["schedule.n_cycle=1"], r"did you mean 'schedule.n_cycles'\?"),
        (["batch_size"], "--set takes field=value"),
        (["batch_size=4", "batch_size=8"], "given twice"),
    ]:
        with pytest.raises(OverrideError, match=message):
            apply_overrides({}, bad)

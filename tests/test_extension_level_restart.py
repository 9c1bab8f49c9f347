"""LevelRestart: a level's first phase runs again from fresh weights when it ends below the success floor."""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest
import torch
from conftest import assert_same_weights, policy_weights, tiny_model, weights_differ

from sb3_hlsl import HLSL
from sb3_hlsl.extensions import ExtensionError, LevelRestart
from sb3_hlsl.model.hierarchy import HigherLevel

#: level 1, level 2's first phase (2 iterations), a retraining of level 1 on level 2, level 2 again
SCHEDULE = [
    {"level": 1, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 2, "annealed_iterations": 1, "initial_epochs": 1, "const_epochs": 1},
    {"level": 1, "iterations": 1, "annealed_iterations": 0, "bootstrap": 2, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
]


def level2_weights(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.hierarchy.level_module(2).state_dict().items()}


def run_records(model):
    records = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        while not model.trainer.done:
            records.append(model.trainer.run_iteration())
    return records


def test_a_floor_every_level_meets_trains_exactly_as_without_the_extension():
    plain = tiny_model(schedule=SCHEDULE, n_levels=2).learn()
    watched = tiny_model(schedule=SCHEDULE, n_levels=2, extensions=[LevelRestart(min_success=0.0)])
    records = run_records(watched)
    assert_same_weights(policy_weights(plain), policy_weights(watched))
    ends = [r for r in records if "level_restart/success" in r.extension_scalars]
    assert len(ends) == 1 and ends[0].phase_index == 1 and not ends[0].restarted  # level 2's first phase only


def test_a_dead_first_phase_runs_again_from_fresh_weights_and_later_phases_are_never_restarted():
    model = tiny_model(schedule=SCHEDULE, n_levels=2, extensions=[LevelRestart(min_success=1.0, max_restarts=2)])
    trainer = model.trainer
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        records = []
        while trainer.phase_index < 2:
            before = level2_weights(model)
            records.append(trainer.run_iteration())
            if records[-1].restarted:
                # the level's weights after a restart are a fresh draw: neither what it learnt nor its old start
                assert weights_differ(before, level2_weights(model))
                assert trainer.iteration == 0 and trainer.phase_index == 1
    # level 2's first phase: 3 attempts of 2 iterations (the tiny model's level 2 never survives its horizon)
    assert [(r.phase_index, r.iteration) for r in records] == [(0, 0)] + [(1, 0), (1, 1)] * 3
    assert [r.restarted for r in records if r.iteration == 1] == [True, True, False]
    assert [r.extension_scalars["level_restart/restarts"] for r in records if r.iteration == 1] == [1.0, 2.0, 2.0]
    assert sum("re-initialised, the phase runs again" in str(w.message) for w in caught) == 2
    assert any("the best attempt (0%) is kept" in str(w.message) for w in caught)
    later = run_records(model)
    assert [r.phase_index for r in later] == [2, 3]
    assert not any(r.restarted or r.extension_scalars for r in later)


def test_out_of_restarts_the_best_attempt_is_kept(monkeypatch):
    model = tiny_model(schedule=SCHEDULE, n_levels=2, extensions=[LevelRestart(min_success=1.0, max_restarts=1)])
    ended = []  # level 2's weights at the end of each attempt that was restarted
    reinitialize = model.hierarchy.reinitialize_level

    def snapshot_then_reinitialize(level: int, seed: int) -> None:
        ended.append(level2_weights(model))
        reinitialize(level, seed)

    monkeypatch.setattr(model.hierarchy, "reinitialize_level", snapshot_then_reinitialize)
    records = run_records(model)
    assert len(ended) == 1
    first, second = [r for r in records if r.phase_index == 1 and r.iteration == 1]
    assert first.restarted and not second.restarted
    assert first.metrics.success_rate == second.metrics.success_rate == 0.0
    # both attempts end at 0%: the earlier is kept, and the later phases train from it
    kept = tiny_model(schedule=SCHEDULE[:2], n_levels=2).learn()
    assert_same_weights(ended[0], level2_weights(kept))  # the first attempt is the plain run's phase
    model2 = tiny_model(schedule=SCHEDULE[:2], n_levels=2, extensions=[LevelRestart(min_success=1.0, max_restarts=1)])
    run_records(model2)
    assert_same_weights(ended[0], level2_weights(model2))


def test_reinitialize_level_is_a_seeded_fresh_draw_that_leaves_the_global_rng_alone():
    model = tiny_model(n_levels=2)
    state = torch.get_rng_state()
    model.hierarchy.reinitialize_level(2, 7)
    assert torch.equal(torch.get_rng_state(), state)
    torch.manual_seed(7)
    expected = HigherLevel(2, len(model.hierarchy.obs_indices), model.hierarchy.config).state_dict()
    torch.set_rng_state(state)
    assert_same_weights(expected, level2_weights(model))
    with pytest.raises(ValueError, match="only levels >= 2 can be re-initialised"):
        model.hierarchy.reinitialize_level(1, 7)


def test_a_run_saved_between_restarts_resumes_to_the_same_weights(tmp_path):
    def make():
        return tiny_model(schedule=SCHEDULE, n_levels=2, extensions=[LevelRestart(min_success=1.0, max_restarts=2)])

    whole = make()
    run_records(whole)
    part = make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        while not part.trainer.run_iteration().restarted:
            pass
        part.trainer.run_iteration()  # inside the second attempt: one restart made, one left
    assert part.trainer.phase_index == 1 and part.trainer.iteration == 1
    part.save(tmp_path / "mid.zip")
    resumed = HLSL.load(tmp_path / "mid.zip", env=gym.make("CartPole-mod"))
    assert resumed.extensions == [LevelRestart(min_success=1.0, max_restarts=2)]
    records = run_records(resumed)
    assert [r.restarted for r in records if r.phase_index == 1 and r.iteration == 1] == [True, False]
    assert_same_weights(policy_weights(whole), policy_weights(resumed))


def test_level_restart_rejects_bad_fields():
    with pytest.raises(ExtensionError, match=r"min_success must be in \[0, 1\]"):
        LevelRestart(min_success=1.5)
    with pytest.raises(ExtensionError, match="max_restarts must be an integer >= 1"):
        LevelRestart(max_restarts=0)
    with pytest.raises(ExtensionError, match="levels must be None or a list of levels >= 2"):
        LevelRestart(levels=[1])
    with pytest.raises(ExtensionError, match=r"names a level above the hierarchy's 2; choose levels in 2..2"):
        tiny_model(n_levels=2, extensions=[LevelRestart(levels=[3])])

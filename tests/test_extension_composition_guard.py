"""CompositionGuard: measures level 2 in the primitive retrainings and undoes an iteration that breaks it."""

from __future__ import annotations

import copy

import pytest
import torch
from conftest import tiny_model, tiny_trainer, trainer_weights

import sb3_hlsl.envs  # noqa: F401  (registers CartPole-mod)
from sb3_hlsl.extensions import CompositionGuard, ExtensionError
from sb3_hlsl.model import HierarchyConfig, SkillHierarchy
from sb3_hlsl.training.schedule import as_schedule
from sb3_hlsl.training.trainer import HLSLTrainer

GUARDED_SCHEDULE = [
    {"level": 1, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 1, "iterations": 3, "annealed_iterations": 1, "bootstrap": 2, "initial_epochs": 1, "const_epochs": 1},
]


def make_trainer(extensions=()) -> HLSLTrainer:
    return tiny_trainer(GUARDED_SCHEDULE, extensions)


def three_level_trainer(schedule, extensions) -> HLSLTrainer:
    """A tiny 3-level CartPole-mod trainer on ``schedule`` (phase dicts), seeded as :func:`make_trainer`."""
    return tiny_trainer(schedule, extensions, HierarchyConfig(n_levels=3, chunk_length=3, n_chunks=3))


def test_the_guard_measures_without_touching_the_run_and_is_inert_when_nothing_breaks():
    plain, guarded = make_trainer(), make_trainer([CompositionGuard(0.5)])
    plain_records = [plain.run_iteration() for _ in range(5)]
    records = [guarded.run_iteration() for _ in range(5)]
    # only the bootstrapped primitive phase is watched; the measurement is a share of the grid
    assert [r.extension_scalars for r in plain_records] == [{}] * 5
    assert [r.extension_scalars for r in records[:2]] == [{}, {}]
    for r in records[2:]:
        assert 0.0 <= r.extension_scalars["composition_guard/level_2_success"] <= 1.0
        assert r.extension_scalars["composition_guard/undone"] == 0.0 and not r.undone
    a, b = trainer_weights(plain), trainer_weights(guarded)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert guarded.env_steps > plain.env_steps  # its rollouts count as env steps
    # measuring draws nothing from the run's streams and gives the same number twice
    guard = guarded.extensions[0]
    assert isinstance(guard, CompositionGuard)
    rng_state, gen_state = guarded.rng.bit_generator.state, guarded.generator.get_state()
    assert guard.level_success(guarded) == guard.level_success(guarded)
    assert guarded.rng.bit_generator.state == rng_state and torch.equal(guarded.generator.get_state(), gen_state)


def test_the_guard_undoes_an_iteration_that_breaks_level_2():
    trainer = make_trainer([CompositionGuard(0.5)])
    for _ in range(3):  # level 1, level 2, and the first bootstrapped primitive iteration
        trainer.run_iteration()
    guard, state = trainer.extensions[0], trainer._phase
    assert state is not None and guard.state_dict()["reference"] is not None
    # Pretend level 2 was far better at the phase start than any model can be: the next iteration
    # must count as breaking it, and be undone.
    guard.load_state_dict({"reference": 3.0})
    before = trainer_weights(trainer)
    optimizer_before = copy.deepcopy(state.optimizer.state_dict())
    pending, epochs = state.pending, state.pending_epochs
    steps_before = trainer.env_steps
    with pytest.warns(UserWarning, match="dropped level 2's success .* the iteration was undone"):
        record = trainer.run_iteration()
    assert record.undone and record.extension_scalars["composition_guard/undone"] == 1.0
    after = trainer_weights(trainer)
    assert all(torch.equal(before[k], after[k]) for k in before)  # every level as before the iteration
    restored = trainer._phase  # mid-phase: the last iteration is still to come
    assert restored is state and restored.pending is pending and restored.pending_epochs == epochs
    assert trainer.env_steps > steps_before  # the undone iteration's samples (and the guard's) still count
    # the optimiser went back too: its moments and step counters are those of before the iteration
    now = restored.optimizer.state_dict()["state"]
    assert now.keys() == optimizer_before["state"].keys() and now
    for key, moments in optimizer_before["state"].items():
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(now[key][name], moments[name])
    # a checkpoint keeps the phase's reference (a resumed run guards against the same number)
    resumed = make_trainer([CompositionGuard(0.5)])
    resumed.hierarchy.load_state_dict(trainer.hierarchy.state_dict())
    resumed.load_state_dict(trainer.state_dict())
    assert resumed.extensions[0].state_dict() == {"reference": {"level_2_success": 3.0}}
    with pytest.warns(UserWarning, match="the iteration was undone"):
        record = trainer.run_iteration()  # the phase goes on from the restored model
    assert record.undone and trainer.done  # (the impossible reference undoes this one too)


def test_the_guard_checks_its_share_and_the_hierarchy():
    with pytest.raises(ExtensionError, match=r"CompositionGuard.share must be in \(0, 1\]"):
        CompositionGuard(1.5)
    one_level = SkillHierarchy(4, 2, (1, 2, 3), HierarchyConfig(n_levels=1))
    with pytest.raises(ExtensionError, match="needs a hierarchy of at least 2 levels"):
        HLSLTrainer(one_level, "CartPole-mod", as_schedule(GUARDED_SCHEDULE[:1], 1), extensions=[CompositionGuard()])


def test_the_expressivity_guard_is_inert_when_nothing_breaks_and_undoes_a_lost_level():
    plain, guarded = make_trainer(), make_trainer([CompositionGuard(0.5, measure="expressivity")])
    for _ in range(5):
        plain.run_iteration()
    records = [guarded.run_iteration() for _ in range(3)]
    hold = records[2].extension_scalars["composition_guard/level_2_hold"]
    assert 0.0 <= hold <= 1.0 and records[2].extension_scalars["composition_guard/undone"] == 0.0
    guard = guarded.extensions[0]
    assert isinstance(guard, CompositionGuard)
    # the planner draws nothing from the run's streams and scores the same model the same way
    rng_state, gen_state = guarded.rng.bit_generator.state, guarded.generator.get_state()
    assert guard.hold_expressivity(guarded) == guard.hold_expressivity(guarded)
    assert guarded.rng.bit_generator.state == rng_state and torch.equal(guarded.generator.get_state(), gen_state)
    # a level-2 hold far above what the tiny model reaches at the phase start: the next iteration breaks it
    guard.load_state_dict({"reference": None, "reference_levels": {"2": 3.0}})  # (a checkpoint of 0.5.x)
    assert guard.state_dict() == {"reference": {"level_2_hold": 3.0}}
    with pytest.warns(UserWarning, match=r"dropped level 2's hold from 300% to \d+%; the iteration was undone"):
        record = guarded.run_iteration()
    assert record.undone and record.extension_scalars["composition_guard/undone"] == 1.0
    guard.load_state_dict({"reference": None, "reference_levels": {"2": 0.05}})
    record = guarded.run_iteration()  # a level that already falls at the phase start has nothing to lose
    assert not record.undone and guarded.done


def test_the_expressivity_guard_is_inert_on_a_level_that_starts_dead():
    plain, guarded = make_trainer(), make_trainer([CompositionGuard(0.5, measure="expressivity")])
    records = []
    for _ in range(5):
        plain.run_iteration()
        records.append(guarded.run_iteration())
    # the tiny model's level 2 drops the pole at once (a hold share near 0): nothing is undone, the same run
    assert all(r.extension_scalars["composition_guard/level_2_hold"] < 0.01 for r in records[2:])
    assert not any(r.undone for r in records)
    a, b = trainer_weights(plain), trainer_weights(guarded)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_the_guard_checks_its_measure_and_the_planners_env():
    with pytest.raises(ExtensionError, match="measure must be one of 'success', 'expressivity', 'both', got 'speed'"):
        CompositionGuard(measure="speed")
    with pytest.raises(ExtensionError, match=r"CompositionGuard\(measure='expressivity'\) measures with the skill"):
        tiny_model("Pendulum-v1", n_levels=2, extensions=[CompositionGuard(measure="expressivity")])


def test_the_guard_on_both_measures_undoes_an_iteration_that_breaks_either():
    guarded = make_trainer([CompositionGuard(0.5, measure="both")])
    records = [guarded.run_iteration() for _ in range(3)]
    scalars = records[2].extension_scalars
    assert {"composition_guard/level_2_success", "composition_guard/level_2_hold"} <= scalars.keys()
    assert scalars["composition_guard/undone"] == 0.0
    guard = guarded.extensions[0]
    assert isinstance(guard, CompositionGuard)
    # success broken, hold kept: undone, and the warning names only what broke
    guard.load_state_dict({"reference": {"level_2_success": 3.0, "level_2_hold": 0.0}})
    with pytest.warns(UserWarning, match=r"dropped level 2's success from 300% to \d+%; the iteration"):
        assert guarded.run_iteration().undone
    # hold broken (its reference above the floor), success kept
    guard.load_state_dict({"reference": {"level_2_success": 0.0, "level_2_hold": 3.0}})
    with pytest.warns(UserWarning, match=r"dropped level 2's hold from 300% to \d+%; the iteration"):
        assert guarded.run_iteration().undone and guarded.done


LEVEL2_GUARDED_SCHEDULE = [
    {"level": 1, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 3, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 2, "annealed_iterations": 0, "bootstrap": 3, "initial_epochs": 1, "const_epochs": 1},
]


@pytest.mark.filterwarnings("ignore:.*undone \\(CompositionGuard\\)")  # the tiny level 2 may break level 3 at once
def test_the_guard_on_bootstrapped_phases_watches_level_3_in_a_level_2_retraining():
    primitive_only = three_level_trainer(LEVEL2_GUARDED_SCHEDULE, [CompositionGuard(0.5)])
    records = [primitive_only.run_iteration() for _ in range(4)]
    assert records[3].extension_scalars == {}  # the default guards level-1 phases only
    trainer = three_level_trainer(LEVEL2_GUARDED_SCHEDULE, [CompositionGuard(0.5, phases="bootstrapped")])
    records = [trainer.run_iteration() for _ in range(4)]
    assert records[2].extension_scalars == {}  # an unbootstrapped phase is not guarded
    assert 0.0 <= records[3].extension_scalars["composition_guard/level_3_success"] <= 1.0
    guard = trainer.extensions[0]
    assert isinstance(guard, CompositionGuard)
    guard.load_state_dict({"reference": {"level_3_success": 3.0}})
    before = trainer_weights(trainer)
    with pytest.warns(UserWarning, match=r"phase 3 \(level 2\), iteration 1: the retrained level 2 dropped "
                                         r"level 3's success from 300% to \d+%; the iteration was undone"):
        record = trainer.run_iteration()
    assert record.undone and trainer.done
    after = trainer_weights(trainer)
    assert all(torch.equal(before[k], after[k]) for k in before)  # level 2 as before the iteration
    with pytest.raises(ExtensionError, match="phases must be one of 'primitive', 'bootstrapped', got 'all'"):
        CompositionGuard(phases="all")


PRIMITIVE_UNDER_LEVEL3_SCHEDULE = [
    {"level": 1, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 3, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
    {"level": 1, "iterations": 2, "annealed_iterations": 0, "bootstrap": 3, "initial_epochs": 1, "const_epochs": 1},
]


@pytest.mark.filterwarnings("ignore:.*undone \\(CompositionGuard\\)")  # the tiny primitives may break a level at once
def test_the_guard_on_every_level_above_watches_level_3_in_a_primitive_retraining():
    next_only = three_level_trainer(PRIMITIVE_UNDER_LEVEL3_SCHEDULE, [CompositionGuard(0.5)])
    records = [next_only.run_iteration() for _ in range(4)]
    assert set(records[3].extension_scalars) == {"composition_guard/level_2_success", "composition_guard/undone"}
    trainer = three_level_trainer(PRIMITIVE_UNDER_LEVEL3_SCHEDULE, [CompositionGuard(0.5, success_levels="all")])
    records = [trainer.run_iteration() for _ in range(4)]
    scalars = records[3].extension_scalars
    assert 0.0 <= scalars["composition_guard/level_2_success"] <= 1.0
    assert 0.0 <= scalars["composition_guard/level_3_success"] <= 1.0
    guard = trainer.extensions[0]
    assert isinstance(guard, CompositionGuard)
    # level 2 kept, level 3 broken: undone, and the warning names level 3 alone
    guard.load_state_dict({"reference": {"level_2_success": 0.0, "level_3_success": 3.0}})
    before = trainer_weights(trainer)
    with pytest.warns(UserWarning, match=r"phase 3 \(level 1\), iteration 1: the retrained primitives dropped "
                                         r"level 3's success from 300% to \d+%; the iteration was undone"):
        record = trainer.run_iteration()
    assert record.undone and trainer.done
    after = trainer_weights(trainer)
    assert all(torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(ExtensionError, match="success_levels must be one of 'next', 'all', got 'top'"):
        CompositionGuard(success_levels="top")

"""CompositionAnchor: the primitive retrainings keep what the codes of the levels above make the primitive do."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch
from conftest import assert_same_weights, policy_weights, tiny_model, tiny_trainer, trainer_weights

import sb3_hlsl.envs  # noqa: F401  (registers CartPole-mod)
from sb3_hlsl import HLSL
from sb3_hlsl.extensions import CompositionAnchor, ExtensionError
from sb3_hlsl.model import HierarchyConfig, SkillHierarchy
from sb3_hlsl.training.schedule import as_schedule
from sb3_hlsl.training.trainer import HLSLTrainer

#: level 1, level 2, then a primitive retraining bootstrapped on level 2 (the anchored phase)
SCHEDULE = [
    {"level": 1, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 2, "const_epochs": 2},
    {"level": 2, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 2, "const_epochs": 2},
    {"level": 1, "iterations": 3, "annealed_iterations": 1, "bootstrap": 2, "initial_epochs": 2, "const_epochs": 2},
]


def make_trainer(extensions=()) -> HLSLTrainer:
    return tiny_trainer(SCHEDULE, extensions)


def run_to_end(trainer: HLSLTrainer) -> list:
    records = []
    while not trainer.done:
        records.append(trainer.run_iteration())
    return records


def test_the_anchor_at_weight_0_measures_without_touching_the_run():
    plain, measured = make_trainer(), make_trainer([CompositionAnchor(weight=0.0, surviving_only=False)])
    plain_records, records = run_to_end(plain), run_to_end(measured)
    a, b = trainer_weights(plain), trainer_weights(measured)
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same training, bit for bit
    assert [r.train.gradient_steps for r in plain_records] == [r.train.gradient_steps for r in records]
    assert measured.env_steps > plain.env_steps  # its rollouts of level 2 count as env steps
    # it logs in the primitive retraining only: no gradient, so no KL, and level 2's agreement
    assert [r.extension_scalars for r in records[:2]] == [{}, {}]
    for r in records[2:]:
        assert r.extension_scalars["composition_anchor/kl"] == 0.0
        assert r.extension_scalars["composition_anchor/positions"] > 0
        assert 0.0 <= r.extension_scalars["composition_anchor/level_2_agreement"] <= 1.0
    # the records: every valid step of the grid's level-2 rollouts, with level 1's code there
    anchor = measured.extensions[0]
    assert isinstance(anchor, CompositionAnchor)
    kept = anchor.state_dict()["records"]
    n = len(kept["levels"])
    assert n > 0 and set(kept["levels"].tolist()) == {2}
    assert kept["observations"].shape == (n, 4) and kept["codes"].shape == (n, 2) and kept["targets"].shape == (n, 2)
    assert torch.allclose(kept["targets"].sum(-1), torch.ones(n))  # action probabilities
    # by default only the rollouts that lasted their horizon are kept: none of the tiny level 2's
    surviving = make_trainer([CompositionAnchor(weight=1.0)])
    surviving_records = run_to_end(surviving)
    assert surviving_records[2].extension_scalars == {"composition_anchor/positions": 0.0}
    assert all(torch.equal(a[k], trainer_weights(surviving)[k]) for k in a)  # nothing to anchor: the plain run


def test_the_anchor_keeps_what_level_2_makes_the_primitive_do():
    # (the tiny level 2 falls: its rollouts up to the fall are the records here)
    plain = make_trainer([CompositionAnchor(weight=0.0, surviving_only=False)])
    anchored = make_trainer([CompositionAnchor(weight=8.0, surviving_only=False)])
    for trainer in (plain, anchored):
        for _ in range(2):  # level 1, level 2: both runs are the same model here
            trainer.run_iteration()
    assert all(torch.equal(trainer_weights(plain)[k], trainer_weights(anchored)[k]) for k in trainer_weights(plain))
    plain_records, records = run_to_end(plain), run_to_end(anchored)
    # the same phase-start records, since the runs were equal at the phase start
    kept = anchored.extensions[0].state_dict()["records"]
    assert torch.equal(kept["codes"], plain.extensions[0].state_dict()["records"]["codes"])
    assert len(records) == 3 and all(r.extension_scalars["composition_anchor/kl"] > 0.0 for r in records)
    # the anchored primitive moved less from what level 2's codes did at the phase start ...
    with torch.no_grad():
        divergence = {
            name: float(CompositionAnchor.divergence(t.hierarchy, kept["observations"], kept["codes"],
                                                     kept["targets"]).mean())
            for name, t in (("plain", plain), ("anchored", anchored))
        }
    assert divergence["anchored"] < divergence["plain"]
    agreement = [r.extension_scalars["composition_anchor/level_2_agreement"] for r in (plain_records[-1], records[-1])]
    assert agreement[1] >= agreement[0]
    # ... while it still trained its own skills (the gradient reaches level 1 only)
    a, b = trainer_weights(plain), trainer_weights(anchored)
    level2 = [k for k in a if k.startswith("levels.1.")]
    assert level2 and all(torch.equal(a[k], b[k]) for k in level2)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("levels.0.decoder"))


def test_a_run_saved_in_the_anchored_phase_resumes_to_the_same_weights():
    reference = make_trainer([CompositionAnchor(weight=2.0)])
    run_to_end(reference)
    stopped = make_trainer([CompositionAnchor(weight=2.0)])
    for _ in range(3):  # into the anchored phase: its records and generator are mid-way
        stopped.run_iteration()
    state = stopped.state_dict()
    resumed = make_trainer([CompositionAnchor(weight=2.0)])
    resumed.hierarchy.load_state_dict(stopped.hierarchy.state_dict())
    resumed.load_state_dict(state)
    run_to_end(resumed)
    a, b = trainer_weights(reference), trainer_weights(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_model_zip_saved_in_the_anchored_phase_resumes_to_the_same_weights(tmp_path):
    options = {"schedule": SCHEDULE, "n_levels": 2, "extensions": [CompositionAnchor(surviving_only=False)]}
    reference = tiny_model(**options).learn()
    model = tiny_model(**options)
    while model.trainer.iterations_done < 3:  # one iteration into the anchored phase
        model.trainer.run_iteration()
    model.save(tmp_path / "mid.zip")
    resumed = HLSL.load(tmp_path / "mid.zip", env=gym.make("CartPole-mod"))
    assert resumed.extensions == [CompositionAnchor(surviving_only=False)]
    resumed.learn(reset_num_timesteps=False)
    assert_same_weights(policy_weights(reference), policy_weights(resumed))


def test_on_a_box_of_actions_the_anchor_keeps_the_mean_actions():
    options = {"schedule": SCHEDULE, "n_levels": 2}
    plain = tiny_model("Pendulum-v1", **options, extensions=[CompositionAnchor(weight=0.0)])
    anchored = tiny_model("Pendulum-v1", **options, extensions=[CompositionAnchor(weight=8.0)])
    records = {}
    for name, model in (("plain", plain), ("anchored", anchored)):
        while not model.trainer.done:
            record = model.trainer.run_iteration()
        records[name] = record.extension_scalars
    # Pendulum never terminates: every step of the grid's level-2 rollouts is a record
    kept = anchored.extensions[0].state_dict()["records"]
    grid_size = len(anchored.trainer.grid)
    assert len(kept["levels"]) == grid_size * anchored.hierarchy.horizon(2)
    assert kept["targets"].shape[1] == 1 and records["anchored"]["composition_anchor/kl"] > 0.0
    # the mean actions moved less from the phase-start ones with the anchor
    error = {name: scalars["composition_anchor/level_2_error"] for name, scalars in records.items()}
    assert error["anchored"] < error["plain"]


def test_the_anchor_checks_its_fields_and_the_hierarchy():
    with pytest.raises(ExtensionError, match="weight must be >= 0"):
        CompositionAnchor(weight=-1.0)
    with pytest.raises(ExtensionError, match="positions must be an integer >= 1"):
        CompositionAnchor(positions=0)
    with pytest.raises(ExtensionError, match="surviving_only must be true or false"):
        CompositionAnchor(surviving_only="yes")  # type: ignore[arg-type]
    one_level = SkillHierarchy(4, 2, (1, 2, 3), HierarchyConfig(n_levels=1))
    with pytest.raises(ExtensionError, match="needs at least 2 levels"):
        HLSLTrainer(one_level, "CartPole-mod", as_schedule(SCHEDULE[:1], 1), extensions=[CompositionAnchor()])

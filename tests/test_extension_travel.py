"""Travel: the selection of levels >= bottom_level also favours skills whose body moves farther."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import MULTI_ITERATION_SCHEDULE, assert_trains_level_2_only, tiny_model
from test_extension_diversity import _batch

from sb3_hlsl.extensions import ExtensionError, Travel
from sb3_hlsl.extensions.diversity import effective_share
from sb3_hlsl.extensions.travel import average_ranks, travel_distance, travel_rank


def test_average_ranks_share_ties_and_ignore_scale() -> None:
    assert average_ranks(np.array([3.0, 1.0, 2.0])).tolist() == [2.0, 0.0, 1.0]
    assert average_ranks(np.array([0.0, 5.0, 0.0, 5.0])).tolist() == [0.5, 2.5, 0.5, 2.5]
    x = np.random.default_rng(0).normal(size=50)
    assert np.array_equal(average_ranks(x), average_ranks(1000.0 * x + 7.0))


def test_the_farthest_skill_either_way_gets_the_most_weight_and_the_term_is_bounded() -> None:
    model = tiny_model(extensions=[Travel(2.0)])
    extension = model.trainer.extensions[0]
    # travel over the shortest candidate's 10 steps; the last skill fell (no weight) after moving far
    batch = _batch([0.1, -2.0, 0.5, 1.0, 0.0, 30.0], [20, 20, 20, 20, 10, 4])
    log_weights = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -np.inf])
    out = extension.selection_log_weights(model.trainer, 2, batch, log_weights)
    assert out[5] == -np.inf
    assert int(np.argmax(out)) == 1  # 2 m to the left is the farthest
    assert out[4] == pytest.approx(0.0) and out[1] == pytest.approx(2.0)  # stillest +0, farthest +weight
    assert np.all(np.diff(out[[4, 0, 2, 3, 1]]) > 0)  # ordered by |travel|
    assert extension.selection_log_weights(model.trainer, 1, batch, log_weights) is log_weights
    # an outlier a thousand times farther weighs no more than the farthest of an ordinary batch
    far = extension.selection_log_weights(model.trainer, 2, _batch([0.1, 0.2, 0.3, 1e3], [10] * 4), np.zeros(4))
    assert far.max() == pytest.approx(2.0) and effective_share(far) > 0.5
    top_only = tiny_model(extensions=[Travel(2.0, bottom_level=3)]).trainer
    assert top_only.extensions[0].selection_log_weights(top_only, 2, batch, log_weights) is log_weights
    level2_only = tiny_model(extensions=[Travel(2.0, top_level=2)]).trainer
    assert level2_only.extensions[0].selection_log_weights(level2_only, 3, batch, log_weights) is log_weights
    assert level2_only.extensions[0].selection_log_weights(level2_only, 2, batch, log_weights)[1] == pytest.approx(2.0)


def test_travel_changes_the_upper_levels_only_and_logs_what_the_selection_keeps() -> None:
    assert_trains_level_2_only(Travel(3.0))

    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[Travel(3.0)])
    records = [model.trainer.run_iteration() for _ in range(5)]
    assert all(r.extension_scalars == {} for r in records[:3])
    for r in records[3:]:
        scalars = r.extension_scalars
        assert 0.0 < scalars["travel/effective_share_after"] <= 1.0
        # tilting the weights towards travel can only raise the selection's mean travel
        assert scalars["travel/travel_after"] >= scalars["travel/travel_before"] - 1e-12 >= 0.0


def test_travel_rejects_bad_fields_and_envs_without_a_position() -> None:
    with pytest.raises(ExtensionError, match=r"Travel.weight must be > 0"):
        Travel(-1.0)
    with pytest.raises(ExtensionError, match=r"Travel.bottom_level must be a level >= 1"):
        Travel(3.0, bottom_level=0)
    with pytest.raises(ExtensionError, match=r"Travel.top_level must be None or a level >= bottom_level=2"):
        Travel(3.0, top_level=1)
    with pytest.raises(ExtensionError, match=r"Travel.top_level must be None or a level >= bottom_level=3"):
        Travel(3.0, bottom_level=3, top_level=2)
    with pytest.raises(ExtensionError, match=r"Travel.primitive_steps must be None or >= 2 steps"):
        Travel(3.0, bottom_level=1, primitive_steps=1)
    with pytest.raises(ExtensionError, match="Travel needs an env that declares where its position lives"):
        tiny_model("CartPole-v1", extensions=[Travel(3.0)])


def test_survivors_only_counts_travel_over_the_whole_horizon_and_a_fall_as_no_travel() -> None:
    model = tiny_model(extensions=[Travel(2.0, survivors_only=True)])
    extension = model.trainer.extensions[0]
    # skill 3 fell at step 10 after moving far; skill 4 moved least of the survivors
    batch = _batch([0.5, -2.0, 1.0, 30.0, 0.1], [20, 20, 20, 10, 20])
    out = extension.selection_log_weights(model.trainer, 2, batch, np.zeros(5))
    assert out[3] == pytest.approx(0.0)  # the faller ranks last, whatever it covered before falling
    assert np.all(out[[0, 1, 2, 4]] > out[3])  # every survivor above every faller
    assert np.all(np.diff(out[[4, 0, 2, 1]]) > 0)  # survivors ordered by |travel| over all 20 steps
    assert out[1] == pytest.approx(2.0)
    # the default span (the shortest candidate's 10 steps) ranks the faller first instead
    common = tiny_model(extensions=[Travel(2.0)]).trainer
    assert int(np.argmax(common.extensions[0].selection_log_weights(common, 2, batch, np.zeros(5)))) == 3
    # no candidate lasts the horizon: every travel ties at 0, so every weight moves by the same
    # constant and the selection (normalised weights) is unchanged
    fallen = _batch([0.5, -2.0, 1.0], [10, 12, 19])
    fallen.observations = torch.nn.functional.pad(fallen.observations, (0, 0, 0, 1))
    assert np.allclose(extension.selection_log_weights(model.trainer, 2, fallen, np.zeros(3)), 1.0)
    with pytest.raises(ExtensionError, match=r"Travel.survivors_only must be True or False"):
        Travel(3.0, survivors_only="yes")  # type: ignore[arg-type]


def test_at_level_1_travel_ranks_each_primitive_held_from_reset_for_level_2s_horizon() -> None:
    primitives_only = {"weight": 2.0, "bottom_level": 1, "top_level": 1}
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[Travel(**primitives_only)])
    trainer, extension = model.trainer, model.trainer.extensions[0]
    pairs = trainer._primitive_sets(trainer.schedule[0], trainer.grid, n_sets=1)[0]  # what level 1's selection scores
    state = trainer.rng.bit_generator.state
    steps_before = trainer.env_steps
    probe = extension.primitive_probe(trainer, pairs)
    # every scored code, held from reset for level 2's horizon (stopping at a fall), its steps counted
    assert len(probe) == len(pairs) and probe.horizon == trainer.hierarchy.horizon(2)
    assert torch.equal(probe.skills, pairs.skills) and probe.level == 1
    assert trainer.env_steps - steps_before == probe.n_steps
    assert len(set(probe.lengths.tolist())) > 1  # some codes fall before others: it is a real rollout
    expected = 2.0 * travel_rank(travel_distance(probe, np.ones(len(probe), bool), [0]), np.ones(len(probe), bool))
    trainer.rng.bit_generator.state = state  # the same env seed: the same (argmax) probe
    out = extension.selection_log_weights(trainer, 1, pairs, np.zeros(len(pairs)))
    assert np.allclose(out, expected) and out.max() == pytest.approx(2.0) and out.min() == pytest.approx(0.0)
    assert extension.selection_log_weights(trainer, 2, pairs, np.zeros(len(pairs))).max() == 0.0  # level 1 alone

    trainer = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[Travel(**primitives_only)]).trainer
    records = [trainer.run_iteration() for _ in range(5)]
    scalars = records[0].extension_scalars  # the one primitive selection (the phase's last iteration selects none)
    assert scalars["travel/travel_after"] > scalars["travel/travel_before"] > 0.0
    assert scalars["travel/effective_share_after"] < scalars["travel/effective_share_before"]
    assert all(r.extension_scalars == {} for r in records[1:])  # level 2's selection is the paper's


def test_survivor_ranks_spread_the_survivors_over_the_whole_scale_and_pin_every_faller_at_zero() -> None:
    travel = [0.5, -2.0, 1.0, 30.0, 0.1, 0.0, 0.0]
    lengths = [20, 20, 20, 10, 20, 5, 12]
    tied = tiny_model(extensions=[Travel(2.0, survivors_only=True)]).trainer
    ranked = tiny_model(extensions=[Travel(2.0, survivors_only=True, survivor_ranks=True)]).trainer
    batch, zeros = _batch(travel, lengths), np.zeros(len(travel))
    before = tied.extensions[0].selection_log_weights(tied, 2, batch, zeros)
    out = ranked.extensions[0].selection_log_weights(ranked, 2, batch, zeros)
    # tied: the three fallers share their mean rank, so they sit well above 0 and the survivors crowd the top
    assert before[[3, 5, 6]] == pytest.approx([2.0 / 6] * 3)
    assert before[[4, 0, 2, 1]] == pytest.approx([1.0, 4 / 3, 5 / 3, 2.0])
    # ranked: every faller at 0; the 4 survivors at 1/4 .. 4/4 of the weight, in order of |travel|
    assert out[[3, 5, 6]].tolist() == [0.0, 0.0, 0.0]
    assert out[[4, 0, 2, 1]] == pytest.approx([0.5, 1.0, 1.5, 2.0])
    # no survivor: the selection is left as it was
    fallen = _batch([1.0, 2.0], [5, 8])
    fallen.observations = torch.nn.functional.pad(fallen.observations, (0, 0, 0, 1))  # horizon 9: both fell
    nobody = ranked.extensions[0].selection_log_weights(ranked, 2, fallen, np.zeros(2))
    assert nobody.tolist() == [0.0, 0.0]
    with pytest.raises(ExtensionError, match="set survivors_only=True too"):
        Travel(2.0, survivor_ranks=True)
    with pytest.raises(ExtensionError, match=r"Travel.survivor_ranks must be True or False"):
        Travel(2.0, survivors_only=True, survivor_ranks=1)  # type: ignore[arg-type]

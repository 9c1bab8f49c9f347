"""Diversity: the selection of levels >= bottom_level also weighs how rare a skill's behaviour is."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import MULTI_ITERATION_SCHEDULE, assert_trains_level_2_only, tiny_model

from sb3_hlsl.extensions import Diversity, ExtensionError
from sb3_hlsl.extensions.diversity import behaviour_novelty, effective_share
from sb3_hlsl.sampling.data import TrajectoryBatch


def test_novelty_is_highest_for_the_rare_behaviour_and_zero_without_spread() -> None:
    rng = np.random.default_rng(0)
    common = rng.normal(0.0, 0.1, size=(20, 2))
    features = np.vstack([common, [[5.0, 5.0]]])  # one skill does something else
    novelty = behaviour_novelty(features)
    assert novelty.shape == (21,) and novelty.min() == 0.0
    assert int(np.argmax(novelty)) == 20
    assert np.all(behaviour_novelty(np.ones((5, 2))) == 0.0)  # no feature has spread
    assert np.all(behaviour_novelty(np.ones((1, 2))) == 0.0)
    with pytest.raises(ValueError, match="finite"):
        behaviour_novelty(np.array([[0.0], [np.nan]]))


def test_with_each_skill_in_its_own_density_the_novelty_is_bounded_by_log_n() -> None:
    rng = np.random.default_rng(1)
    common = rng.normal(0.0, 0.1, size=(40, 2))
    for far in (5.0, 50.0):
        features = np.vstack([common, [[far, far]]])
        loo, own = behaviour_novelty(features), behaviour_novelty(features, leave_one_out=False)
        assert int(np.argmax(own)) == 40 and own.min() == 0.0
        assert own[40] <= np.log(41) + 1e-9  # an isolated skill weighs as much as a cluster, no more
        assert loo[40] > 10 * own[40]  # leave-one-out grows with the outlier's distance
    # the two agree on the order of skills that all have neighbours
    spread = rng.normal(size=(60, 2))
    loo, own = behaviour_novelty(spread), behaviour_novelty(spread, leave_one_out=False)
    assert np.corrcoef(loo, own)[0, 1] > 0.9


def test_effective_share_is_one_for_uniform_weights_and_one_over_n_for_one_skill() -> None:
    assert effective_share(np.zeros(8)) == pytest.approx(1.0)
    assert effective_share(np.array([0.0, -np.inf, -np.inf, -np.inf])) == pytest.approx(1.0)  # one candidate
    assert effective_share(np.array([0.0, -50.0, -50.0, -50.0])) == pytest.approx(0.25, abs=1e-6)
    assert effective_share(np.full(3, -np.inf)) == 0.0


def _batch(travel: list[float], lengths: list[int]) -> TrajectoryBatch:
    """CartPole-mod-like rollouts: the cart (obs dim 0) moves ``travel[i] / (T - 1)`` a step, velocity 0."""
    n, t = len(travel), max(lengths)
    obs = torch.zeros(n, t, 4)
    for i, d in enumerate(travel):
        obs[i, :, 0] = torch.linspace(0.0, d, t)
    return TrajectoryBatch(
        observations=obs, actions=torch.zeros(n, t, dtype=torch.int64), probs=torch.full((n, t, 2), 0.5),
        lengths=torch.tensor(lengths), level=2, source=torch.zeros(n, dtype=torch.int64),
        terminated=torch.zeros(n, dtype=torch.bool),
    )


def test_the_rare_direction_gets_more_weight_and_dropped_skills_stay_dropped() -> None:
    model = tiny_model(extensions=[Diversity(0.5)])
    extension = model.trainer.extensions[0]
    batch = _batch([1.0, 1.1, 0.9, 1.05, -1.0, 3.0], [10, 10, 10, 10, 10, 4])
    log_weights = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -np.inf])  # the last skill fell: no weight
    out = extension.selection_log_weights(model.trainer, 2, batch, log_weights)
    assert out[5] == -np.inf
    assert int(np.argmax(out)) == 4  # the one skill that goes left
    assert np.all(out[:5] >= 0.0)
    assert extension.selection_log_weights(model.trainer, 1, batch, log_weights) is log_weights  # level 1: untouched
    # an outlier far from the rest: the bounded density keeps the selection spread, leave-one-out does not
    far = _batch([1.0, 1.1, 0.9, 1.05, 0.95, 40.0], [10] * 6)
    shares = {}
    for density in ("leave_one_out", "self"):
        ext = tiny_model(extensions=[Diversity(1.0, density=density)]).trainer.extensions[0]
        shares[density] = effective_share(ext.selection_log_weights(model.trainer, 2, far, np.zeros(6)))
    assert shares["self"] > 0.5 > shares["leave_one_out"]
    top_only = tiny_model(extensions=[Diversity(0.5, bottom_level=3)]).trainer
    assert top_only.extensions[0].selection_log_weights(top_only, 2, batch, log_weights) is log_weights


def test_diversity_changes_the_upper_levels_only_and_logs_how_it_flattens_the_selection() -> None:
    assert_trains_level_2_only(Diversity(1.0))

    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[Diversity(1.0)])
    records = [model.trainer.run_iteration() for _ in range(5)]
    # level 1 gets no novelty, and level 2's first iteration samples the prior: no selection yet
    assert all(r.extension_scalars == {} for r in records[:3])
    for r in records[3:]:
        before, after = r.extension_scalars["diversity/effective_share_before"], \
            r.extension_scalars["diversity/effective_share_after"]
        assert 0.0 < before <= 1.0 and 0.0 < after <= 1.0


def test_diversity_rejects_bad_fields_and_envs_without_a_position() -> None:
    with pytest.raises(ExtensionError, match=r"Diversity.weight must be > 0"):
        Diversity(0.0)
    with pytest.raises(ExtensionError, match=r"Diversity.bottom_level must be a level >= 2"):
        Diversity(0.3, bottom_level=1)
    with pytest.raises(ExtensionError, match=r"Diversity.density must be 'leave_one_out' or 'self'"):
        Diversity(0.3, density="kde")
    with pytest.raises(ExtensionError, match="declares where its position lives"):
        tiny_model("CartPole-v1", extensions=[Diversity(0.3)])

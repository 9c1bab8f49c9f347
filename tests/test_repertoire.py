"""Skill-repertoire metrics: the estimators on hand-made trajectories with known answers, then the probe."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sb3_hlsl.envs import EnvDescriptor, env_descriptor
from sb3_hlsl.evaluation import repertoire, repertoire_stats
from sb3_hlsl.evaluation.repertoire import ProbeConfig, RepertoireMetrics, repertoire_metrics
from sb3_hlsl.evaluation.repertoire_stats import (
    BEHAVIOUR_FEATURES,
    behaviour_features,
    chained_episode_lengths,
    consistency,
    cruise_share,
    dimension_usage,
    held_out_predictions,
    hold_still_share,
    mutual_information,
    n_eff,
)

N_STARTS = 40


# ------------------------------------------------------------------ descriptor
def test_cartpole_declares_its_velocity_and_generic_envs_do_not():
    assert env_descriptor("CartPole-mod").velocity_dim == 1
    assert EnvDescriptor.generic(4).velocity_dim is None
    assert EnvDescriptor((1, 2, 3), 0, 2, 0.5).velocity_dim is None  # old positional calls still work
    with pytest.raises(ValueError, match="velocity_dim"):
        EnvDescriptor((0, 1), velocity_dim=-1)
    with pytest.raises(ValueError, match="velocity_dim"):
        EnvDescriptor((0, 1), velocity_dim=4).check(4)


# ------------------------------------------------------------------ steadiness
def test_hold_still_parked_in_the_band_is_exactly_one_and_padding_is_ignored():
    t = 100
    x_dot = np.zeros((3, t))
    theta = np.full((3, t), 0.05)
    lengths = np.array([100, 60, 1])
    x_dot[1, 60:] = 5.0  # padding after the length: far outside the band, must not count
    theta[2, 1:] = 1.0
    np.testing.assert_array_equal(hold_still_share(x_dot, theta, lengths), [1.0, 1.0, 1.0])


def test_hold_still_counts_the_share_of_steps_in_the_band():
    t = 100
    x_dot = np.zeros((4, t))
    theta = np.zeros((4, t))
    x_dot[0, 50:] = 0.8  # leaves the band (speed) for the second half
    theta[1, ::2] = -0.3  # leaves it (angle) every other step
    x_dot[2] = 0.3  # on the edge: the band is strict
    share = hold_still_share(x_dot, theta, np.full(4, t))
    np.testing.assert_allclose(share, [0.5, 0.5, 0.0, 1.0])


def test_hold_still_over_the_horizon_counts_a_fall_against_the_skill():
    x_dot, theta = np.zeros((1, 100)), np.zeros((1, 100))
    assert hold_still_share(x_dot, theta, np.array([50]), horizon=100)[0] == pytest.approx(0.5)
    assert hold_still_share(x_dot, theta, np.array([0]))[0] == 0.0
    with pytest.raises(ValueError, match="horizon"):
        hold_still_share(x_dot, theta, np.array([100]), horizon=80)


def test_cruise_at_plus_one_meets_the_plus_one_target_only():
    t = 150
    x_dot = np.ones((1, t))
    lengths = np.array([t])
    assert cruise_share(x_dot, lengths, target=1.0)[0] == 1.0
    assert cruise_share(x_dot, lengths, target=-1.0)[0] == 0.0


def test_cruise_skips_the_start_and_ignores_padding():
    t = 150
    x_dot = np.ones((3, t))
    x_dot[:, :49] = 0.0  # accelerating: inside the skipped steps
    x_dot[1, 100:] = -3.0  # padding of row 1 (length 100)
    x_dot[2, 99:] = 1.2  # within the 0.25 band
    lengths = np.array([t, 100, t])
    np.testing.assert_array_equal(cruise_share(x_dot, lengths, 1.0), [1.0, 1.0, 1.0])
    # half of row 0's counted steps off target
    x_dot[0, 49 + 50 :] = 2.0
    assert cruise_share(x_dot, lengths, 1.0)[0] == pytest.approx(50 / 101)
    # no step after the skip: 0; over the horizon a short row scores its share of the horizon's steps
    assert cruise_share(x_dot, np.array([t, 40, t]), 1.0)[1] == 0.0
    assert cruise_share(x_dot, lengths, 1.0, horizon=t)[1] == pytest.approx(51 / 101)


# ------------------------------------------------------------------ consistency
def test_consistency_identical_outcomes_within_skills_give_ratio_zero():
    labels = np.repeat(np.arange(16), N_STARTS)
    ratio, within, between = consistency(10.0 * labels, labels)
    assert ratio == 0.0 and within == 0.0
    assert between == pytest.approx(np.std(10.0 * np.arange(16)))


def test_consistency_outcomes_independent_of_the_skill_give_a_large_ratio():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(16), N_STARTS)
    ratio, within, _ = consistency(rng.normal(0.0, 5.0, labels.size), labels)
    assert ratio > 1.0
    assert within == pytest.approx(5.0, rel=0.15)
    assert consistency(np.ones(8), np.repeat(np.arange(4), 2))[0] == math.inf


# ------------------------------------------------------------------ N_eff
def _grid_skills(seed: int, dead_axis: bool = False, noise: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """16 skills on a 4 x 4 grid, 40 starts each: 6 features, linear in the grid coordinates, plus noise."""
    rng = np.random.default_rng(seed)
    i, j = np.divmod(np.arange(16), 4)
    coords = np.stack([i, 0 * j if dead_axis else j], axis=1).astype(np.float64)  # (16, 2)
    mixing = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, -1.0], [0.5, 2.0], [2.0, 0.3]])  # (6, 2)
    labels = np.repeat(np.arange(16), N_STARTS)
    features = coords[labels] @ mixing.T + rng.normal(0.0, noise, (labels.size, 6))
    return features, labels


def test_n_eff_counts_sixteen_separable_skills():
    value, chance = n_eff(*_grid_skills(0))
    assert 13.0 <= value <= 16.0
    assert chance < 2.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_n_eff_with_one_dead_axis_is_at_most_four(seed):
    value, _ = n_eff(*_grid_skills(seed, dead_axis=True))
    assert 3.0 <= value <= 4.0


def test_n_eff_of_noise_is_about_its_chance_level():
    rng = np.random.default_rng(3)
    labels = np.repeat(np.arange(16), N_STARTS)
    value, chance = n_eff(rng.normal(size=(labels.size, 6)), labels)
    assert value < 2.0 and chance < 2.0
    assert abs(value - chance) < 0.5


def test_held_out_predictions_recover_separable_labels_and_need_two_starts():
    features, labels = _grid_skills(0)
    labels = labels * 10 + 7  # any label values
    np.testing.assert_array_equal(held_out_predictions(features, labels), labels)
    with pytest.raises(ValueError, match="2 samples"):
        held_out_predictions(features[:16], np.arange(16))


def test_mutual_information_of_known_confusions():
    assert mutual_information(np.eye(16) * 40) == pytest.approx(math.log(16))
    assert mutual_information(np.ones((4, 4)) * 10) == 0.0
    blocks = np.kron(np.eye(4), np.ones((4, 4))) * 10  # 4 groups of 4 indistinguishable skills
    assert mutual_information(blocks, bias_correction=0.0) == pytest.approx(math.log(4))
    assert mutual_information(blocks) < math.log(4)


def test_behaviour_features_of_a_steady_drift():
    t, v = 100, 0.5
    x_dot = np.full((1, t), v)
    x = 0.02 * v * np.arange(t)[None, :] + 3.0
    theta = np.full((1, t), -0.1)
    x[0, 80:] = 99.0  # padding
    f = behaviour_features(x, x_dot, theta, np.array([80]), horizon=100)[0]
    expected = dict(zip(BEHAVIOUR_FEATURES, f))
    assert expected["travel"] == pytest.approx(0.02 * v * 79)
    assert expected["mean_velocity"] == pytest.approx(v)
    assert expected["late_velocity"] == pytest.approx(v)
    assert expected["velocity_sd"] == pytest.approx(0.0, abs=1e-12)
    assert expected["mean_angle"] == pytest.approx(-0.1)
    assert expected["mean_abs_angle"] == pytest.approx(0.1)
    assert expected["max_abs_angle"] == pytest.approx(0.1)
    assert expected["survived_fraction"] == pytest.approx(0.8)


# ------------------------------------------------------------------ dimension usage
def test_dimension_usage_of_a_dead_dimension():
    grid = np.linspace(-2.0, 2.0, 16)
    mu = np.stack([grid, np.full(16, 0.3)], axis=1)
    logvar = np.stack([np.full(16, -4.0), np.zeros(16)], axis=1)
    usage = dimension_usage(mu, logvar)
    assert usage["mu_var"][0] == pytest.approx(np.var(grid))
    assert usage["mu_var"][1] == pytest.approx(0.0, abs=1e-12)
    assert usage["sigma_mean"][1] == pytest.approx(1.0)
    assert usage["sigma_mean"][0] == pytest.approx(math.exp(-2.0))


# ------------------------------------------------------------------ composability
def test_chained_episode_lengths_stop_at_the_first_fall_and_the_limit():
    lengths = np.array([[49, 49, 49], [49, 12, 49], [30, 49, 49], [49, 49, 49]])
    fell = np.array([[False, False, False], [False, True, True], [True, False, True], [False, False, True]])
    got = chained_episode_lengths(lengths, fell, limit=120)
    # never fell: cut at the limit; fell in link 2 after 49 + 12; fell at once; fell in link 3, but past the limit
    np.testing.assert_array_equal(got, [120, 61, 30, 120])
    np.testing.assert_array_equal(chained_episode_lengths(lengths, fell, limit=1000), [147, 61, 30, 147])
    with pytest.raises(ValueError, match="n_chains, n_segments"):
        chained_episode_lengths(lengths[0], fell[0], 10)


# ------------------------------------------------------------------ the probe on a trained model
@pytest.mark.parametrize("level", [1, 2, 3])
def test_repertoire_metrics_of_a_tiny_trained_model(trained_model, level):
    hierarchy = trained_model.hierarchy
    m = repertoire_metrics(hierarchy, level, config=ProbeConfig(n_points=2, n_starts=4, still_points=3))
    assert isinstance(m, RepertoireMetrics)
    assert m.level == level and m.horizon == hierarchy.horizon(level)
    assert m.n_skills_probed == 4 and m.n_starts == 4
    assert 1.0 - 1e-9 <= m.n_eff <= m.n_skills_probed + 1e-9
    assert 1.0 - 1e-9 <= m.n_eff_chance <= m.n_skills_probed + 1e-9
    assert 0.0 <= m.survival_reset <= 1.0
    assert m.survival_warm is None or 0.0 <= m.survival_warm <= 1.0
    assert m.chain_steps == 1000 and m.chain_length is not None and 1.0 <= m.chain_length <= 1000.0
    small = ProbeConfig(n_points=2, n_starts=2, still_points=1)
    capped = repertoire_metrics(hierarchy, level, config=dataclasses.replace(small, chains=8, chain_steps=1))
    assert capped.chain_length == 1.0  # the first step from reset never falls: every episode is cut at the limit
    assert repertoire_metrics(hierarchy, level, config=dataclasses.replace(small, chains=0)).chain_length is None
    assert len(m.mu_var) == len(m.sigma_mean) == len(m.decoder_sensitivity) == 2
    assert all(v >= 0.0 and math.isfinite(v) for v in m.mu_var + m.decoder_sensitivity)
    assert all(s > 0.0 and math.isfinite(s) for s in m.sigma_mean)
    assert m.travel_within_sd is not None and m.travel_between_sd is not None and m.travel_spread is not None
    assert m.consistency is not None and m.consistency >= 0.0
    assert m.hold_still_best is not None and 0.0 <= m.hold_still_best <= 1.0
    assert m.cruise_best is not None and set(m.cruise_best) == {-1.0, 1.0}
    assert all(0.0 <= s <= 1.0 for s in m.cruise_best.values())
    flat = m.to_dict()
    assert {"n_eff", "n_eff_chance", "mu_var_0", "mu_var_1", "sigma_mean_1", "decoder_sensitivity_0",
            "survival_reset", "chain_length", "hold_still_best", "cruise_+1.0", "cruise_-1.0",
            "travel_spread"} <= set(flat)
    assert all(isinstance(v, float) for v in flat.values())


def test_repertoire_metrics_leave_out_what_the_descriptor_does_not_declare(trained_model):
    config = ProbeConfig(n_points=2, n_starts=3, still_points=2, descriptor=EnvDescriptor((1, 2, 3)))
    m = repertoire_metrics(trained_model.hierarchy, 2, config=config)
    assert m.consistency is None and m.travel_spread is None
    assert m.hold_still_best is None and m.cruise_best is None
    assert 1.0 - 1e-9 <= m.n_eff <= 4.0 + 1e-9  # from the generic per-dimension features
    assert "cruise_+1.0" not in m.to_dict() and "consistency" not in m.to_dict()


# ------------------------------------------------------------------ the probe's config
def test_probe_config_defaults_and_normalisation():
    config = ProbeConfig()
    assert (config.n_points, config.n_starts, config.still_points, config.still_starts) == (4, 40, 9, 8)
    assert config.chain_steps == repertoire.CHAIN_STEPS and config.cruise_skip is None
    listed = ProbeConfig(cruise_targets=[0, np.float32(1.5)], n_points=np.int64(3))
    assert listed.cruise_targets == (0.0, 1.5) and type(listed.n_points) is int
    assert hash(listed) == hash(ProbeConfig(cruise_targets=(0.0, 1.5), n_points=3))  # frozen, normalised
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.n_points = 2  # type: ignore[misc]


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("n_starts", 1, "n_starts must be an integer >= 2"),
        ("n_points", 0, "n_points must be an integer >= 1"),
        ("still_starts", 2.0, "still_starts must be an integer"),
        ("chains", -1, "chains must be an integer >= 0"),
        ("chain_steps", True, "chain_steps must be an integer"),
        ("seed", -3, "seed must be an integer >= 0"),
        ("latent_scale", 0.0, "latent_scale must be a finite number > 0"),
        ("sensitivity_step", math.inf, "sensitivity_step must be a finite number > 0"),
        ("cruise_skip", -1, "cruise_skip must be an integer >= 0"),
        ("cruise_targets", (1.0, math.nan), "cruise_targets must be finite"),
        ("cruise_targets", 1.0, "cruise_targets must be a sequence"),
        ("descriptor", "CartPole-mod", "descriptor must be an EnvDescriptor"),
    ],
)
def test_probe_config_rejects_bad_fields(field, value, match):
    with pytest.raises(ValueError, match=match):
        ProbeConfig(**{field: value})


def test_the_estimators_stay_importable_from_the_probe_module():
    for name in repertoire_stats.__all__:
        assert getattr(repertoire, name) is getattr(repertoire_stats, name) and name in repertoire.__all__
    with pytest.raises(TypeError, match="ProbeConfig"):
        repertoire_metrics(None, 1, config={"n_points": 2})  # type: ignore[arg-type]


def test_locomotion_features_read_travel_velocity_and_the_torsos_height():
    t = np.arange(10, dtype=np.float64)
    x = np.stack([0.1 * t, -0.2 * t])  # two bodies: forward at 1 m/s, backward at 2 m/s (dt 0.1)
    x_dot = np.stack([np.full(10, 1.0), np.full(10, -2.0)])
    height = np.stack([np.full(10, 1.25), 1.0 + 0.1 * (t % 2)])  # upright; bobbing 1.0 / 1.1
    features = repertoire_stats.locomotion_features(x, x_dot, height, np.array([10, 6]), horizon=10)
    assert features.shape == (2, 7)
    np.testing.assert_allclose(features[0], [0.9, 1.0, 1.0, 0.0, 1.25, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(features[1, :3], [-1.0, -2.0, -2.0])
    np.testing.assert_allclose(features[1, 4:], [1.05, 0.05, 0.6])  # only the 6 valid steps count


def test_locomotion_features_tell_sideways_walkers_apart_by_the_lateral_position():
    # 2 skills x 20 starts on a plane: the same x and height, one walking +y, the other -y (noise per start)
    rng = np.random.default_rng(0)
    n, t = 40, 12
    steps = np.arange(t, dtype=np.float64)[None, :]
    x = 0.05 * steps + 0.01 * rng.standard_normal((n, 1))
    x_dot = np.full((n, t), 0.5)
    height = np.full((n, t), 0.6)
    labels = np.repeat([0, 1], 20)
    direction = np.where(labels == 0, 1.0, -1.0)[:, None]
    y = direction * 0.1 * steps + 0.02 * rng.standard_normal((n, t))
    lengths = np.full(n, t)
    flat = repertoire_stats.locomotion_features(x, x_dot, height, lengths, horizon=t)
    planar = repertoire_stats.locomotion_features(x, x_dot, height, lengths, horizon=t, lateral=y)
    assert flat.shape == (n, 7) and planar.shape == (n, 11)
    np.testing.assert_allclose(planar[:, :7], flat)
    np.testing.assert_allclose(planar[0, 7], y[0, -1] - y[0, 0])  # the lateral travel
    # the mean per-step displacement of the 12 valid steps: 11 differences, the last one repeated
    d = np.diff(y[0])
    np.testing.assert_allclose(planar[0, 8], (d.sum() + d[-1]) / t)
    assert repertoire_stats.n_eff(flat, labels)[0] < 1.3  # x alone: one behaviour
    assert repertoire_stats.n_eff(planar, labels)[0] > 1.9  # with y: two
    short = repertoire_stats.locomotion_features(
        x[:2], x_dot[:2], height[:2], np.array([1, 3]), horizon=t, lateral=y[:2]
    )
    assert short[0, 8] == 0.0 and np.isclose(short[1, 8], (y[1, 1] - y[1, 0] + 2 * (y[1, 2] - y[1, 1])) / 3)
    with pytest.raises(ValueError, match="lateral and height"):
        repertoire_stats.locomotion_features(x, x_dot, height, lengths, lateral=y[:, :5])

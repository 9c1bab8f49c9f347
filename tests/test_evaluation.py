"""Grid skill metrics and the latent-space diagnostics image."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys

import numpy as np
import pytest
import torch
from conftest import tiny_hierarchy
from gymnasium.error import DependencyNotInstalled

from sb3_hlsl.envs import BatchCartPoleMod, make_batch_env
from sb3_hlsl.evaluation import SkillMetrics, grid_posteriors, latent_map_image, metrics_from_batch, skill_metrics
from sb3_hlsl.model import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid

GRID = latent_grid(3, 2)  # 9 skills


def grid_rollout(model: SkillHierarchy, level: int, env: BatchCartPoleMod) -> TrajectoryBatch:
    batch, _ = rollout(model, level, torch.from_numpy(GRID), env)
    return batch


@pytest.mark.parametrize("level", [2, 3])
def test_metrics_match_the_batch_computed_by_hand(level: int):
    model = tiny_hierarchy()
    horizon = model.horizon(level)
    metrics = skill_metrics(model, level, BatchCartPoleMod(9, seed=0), GRID)
    batch = grid_rollout(model, level, BatchCartPoleMod(9, seed=0))  # same seed: the same rollouts
    lengths = batch.lengths.numpy()
    assert isinstance(metrics, SkillMetrics)
    assert metrics.level == level and metrics.n_skills == 9 and metrics.horizon == horizon
    assert np.all((lengths >= 1) & (lengths <= horizon))
    assert metrics.success_rate == pytest.approx(np.sum(lengths == horizon) / 9)
    assert metrics.median_length == pytest.approx(np.median(lengths))
    assert metrics.mean_length == pytest.approx(lengths.mean())
    # x_0 is the reset state's position, x_final the env's position after the rollout.
    x0 = BatchCartPoleMod(9, seed=0).reset()[:, 0]
    np.testing.assert_allclose(batch.observations[:, 0, 0].numpy(), x0, rtol=0, atol=1e-6)
    travel = batch.final_states[:, 0] - x0
    assert metrics.travel_min == pytest.approx(travel.min(), abs=1e-6)
    assert metrics.travel_max == pytest.approx(travel.max(), abs=1e-6)
    assert metrics.travel_range == pytest.approx(np.ptp(travel), abs=1e-6)
    assert metrics.travel_std == pytest.approx(travel.std(), abs=1e-6)
    assert metrics.travel_range > 0  # the scaled-up skills really move the cart differently


def test_metrics_formulas_on_a_synthetic_batch():
    """Known lengths and end positions: success counts exactly the full-horizon rows."""
    t = 10
    lengths = torch.tensor([10, 3, 10, 7])
    obs = torch.zeros(4, t, 4)
    obs[:, 0, 0] = torch.tensor([0.0, 1.0, -1.0, 0.5])
    final = np.zeros((4, 4))
    final[:, 0] = [2.0, 1.0, -4.0, 0.0]
    batch = TrajectoryBatch(
        observations=obs,
        actions=torch.zeros(4, t, dtype=torch.long),
        probs=torch.full((4, t, 2), 0.5),
        lengths=lengths,
        level=2,
        final_states=final,
    )
    m = metrics_from_batch(batch, 2, t, position_dim=0)
    assert m.success_rate == 0.5 and m.median_length == 8.5 and m.mean_length == 7.5
    travel = np.array([2.0, 0.0, -3.0, -0.5])
    assert (m.travel_min, m.travel_max, m.travel_range) == (-3.0, 2.0, 5.0)
    assert m.travel_std == pytest.approx(travel.std())
    d = m.to_dict()
    assert d["success_rate"] == 0.5 and d["travel_range"] == 5.0 and d["horizon"] == t
    assert all(isinstance(v, int | float) for v in d.values())
    # Without a position dimension there is nothing to travel: no travel keys, no final states needed.
    no_pos = metrics_from_batch(dataclasses.replace(batch, final_states=None), 2, t, position_dim=None)
    assert no_pos.travel_std is None and not any(k.startswith("travel") for k in no_pos.to_dict())
    with pytest.raises(ValueError, match="final_states"):
        metrics_from_batch(dataclasses.replace(batch, final_states=None), 2, t, position_dim=0)
    with pytest.raises(ValueError, match="horizon"):
        metrics_from_batch(batch, 2, 5, position_dim=0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.success_rate = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("level", [2, 3])
def test_no_fall_env_reaches_the_horizon(level: int):
    model = tiny_hierarchy()
    env = BatchCartPoleMod(9, theta_threshold_radians=1e9, seed=0)
    metrics = skill_metrics(model, level, env, GRID)
    assert metrics.success_rate == 1.0
    assert metrics.median_length == metrics.mean_length == model.horizon(level)


def test_rollout_batch_reuse_gives_the_same_numbers():
    model = tiny_hierarchy()
    sampled = skill_metrics(model, 3, BatchCartPoleMod(9, seed=0), GRID)
    batch = grid_rollout(model, 3, BatchCartPoleMod(9, seed=0))
    env = BatchCartPoleMod(9, seed=123)
    before = env.reset().copy()
    reused = skill_metrics(model, 3, env, GRID, rollout_batch=batch)
    assert reused == sampled
    np.testing.assert_array_equal(env.observe(), before)  # nothing was run
    with pytest.raises(ValueError, match="level"):
        skill_metrics(model, 2, env, GRID, rollout_batch=batch)
    with pytest.raises(ValueError, match="rows"):
        skill_metrics(model, 3, env, latent_grid(2, 2), rollout_batch=batch)


def test_env_id_builds_a_seeded_batch_env():
    model = tiny_hierarchy()
    from_id = skill_metrics(model, 3, "CartPole-mod", GRID, seed=5)
    built = skill_metrics(model, 3, make_batch_env("CartPole-mod", 9, 5), GRID)
    assert from_id == built
    with pytest.raises(ValueError, match="copies"):
        skill_metrics(model, 3, BatchCartPoleMod(4, seed=0), GRID)


def test_default_grid_has_400_skills():
    model = tiny_hierarchy()
    metrics = skill_metrics(model, 2, "CartPole-mod")
    assert metrics.n_skills == 400 and metrics.horizon == 12


def test_level1_metrics_and_posteriors():
    model = tiny_hierarchy()
    metrics = skill_metrics(model, 1, BatchCartPoleMod(9, seed=0), GRID)
    assert metrics.level == 1 and metrics.horizon == model.horizon(1) == 3
    assert 0.0 <= metrics.success_rate <= 1.0 and 1 <= metrics.median_length <= 3
    batch = grid_rollout(model, 1, BatchCartPoleMod(9, seed=0))
    mu, logvar = grid_posteriors(model, 1, batch)
    assert mu.shape == logvar.shape == (9, 2) and not mu.requires_grad
    expected, _ = model.encode(1, batch.observations, actions=batch.actions)
    torch.testing.assert_close(mu, expected.detach())


def test_grid_posteriors_use_lengths():
    model = tiny_hierarchy()
    batch = grid_rollout(model, 3, BatchCartPoleMod(9, seed=0))
    mu, logvar = grid_posteriors(model, 3, batch)
    assert mu.shape == logvar.shape == (9, 2) and torch.isfinite(mu).all() and torch.isfinite(logvar).all()
    expected_mu, expected_logvar = model.encode(3, batch.observations, lengths=batch.lengths)
    torch.testing.assert_close(mu, expected_mu.detach())
    torch.testing.assert_close(logvar, expected_logvar.detach())


# ---------------------------------------------------------------------------------- latent map
needs_matplotlib = pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None, reason="matplotlib extra")


def random_posteriors(seed: int, n: int = 20, dim: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1.5, (n, dim)), rng.normal(-2, 0.5, (n, dim)), rng.integers(1, 71, n)


@needs_matplotlib
def test_latent_map_image_is_a_non_blank_rgb_image():
    mu, logvar, lengths = random_posteriors(0)
    image = latent_map_image(mu, logvar, lengths, 70, title="level 2, iteration 0")
    assert image.shape == (480, 480, 3) and image.dtype == np.uint8
    assert image.std() > 10  # not a blank canvas
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # ellipses in many colours + colour bar


@needs_matplotlib
@pytest.mark.slow  # draws several images
def test_latent_map_image_depends_on_its_inputs():
    mu, logvar, lengths = random_posteriors(1)
    a = latent_map_image(mu, logvar, lengths, 70, size=200)
    assert a.shape == (200, 200, 3)
    np.testing.assert_array_equal(a, latent_map_image(mu, logvar, lengths, 70, size=200))  # deterministic
    assert not np.array_equal(a, latent_map_image(mu + 1.0, logvar, lengths, 70, size=200))
    assert not np.array_equal(a, latent_map_image(mu, logvar, 71 - lengths, 70, size=200))


@needs_matplotlib
def test_latent_map_image_plots_the_first_two_dims_and_survives_bad_values():
    mu, logvar, lengths = random_posteriors(2, dim=4)
    wide = latent_map_image(mu, logvar, lengths, 70, size=160)
    np.testing.assert_array_equal(wide, latent_map_image(mu[:, :2], logvar[:, :2], lengths, 70, size=160))
    mu[0] = np.nan
    logvar[1] = 1e6
    assert latent_map_image(mu, logvar, lengths, 70, size=160).shape == (160, 160, 3)
    assert latent_map_image(mu[:, :1], logvar[:, :1], lengths, 70, size=160).shape == (160, 160, 3)
    with pytest.raises(ValueError, match="lengths"):
        latent_map_image(mu, logvar, lengths[:-1], 70)


def test_latent_map_without_matplotlib_names_the_extra(monkeypatch: pytest.MonkeyPatch):
    names = [n for n in sys.modules if n == "matplotlib" or n.startswith("matplotlib.")]
    for name in {*names, "matplotlib", "matplotlib.figure", "matplotlib.backends.backend_agg"}:
        monkeypatch.setitem(sys.modules, name, None)
    mu, logvar, lengths = random_posteriors(3)
    with pytest.raises(DependencyNotInstalled, match=r"sb3-hlsl\[extra\]"):
        latent_map_image(mu, logvar, lengths, 70)

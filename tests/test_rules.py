"""Unit tests of the pure HLSL rules (selection, filtering, repulsion, beta, loss).

Inputs are hand-made and expected values hand-computed (see the comments next to each).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.filtering import argmax_share_cap, filter_level_sets, percentile_filter, ratio_rule, split_ties
from sb3_hlsl.sampling.level_sets import SetLayout
from sb3_hlsl.sampling.repulsion import (
    REPULSION_RANKS,
    bootstrap_positions,
    confidence_band_mask,
    edge_flip_mask,
    flip_actions,
)
from sb3_hlsl.sampling.selection import (
    latent_grid,
    length_floor,
    logsumexp,
    residual_resample,
    selection_log_weights,
)
from sb3_hlsl.training.beta import BetaSchedule, logistic_beta, n_batches
from sb3_hlsl.training.loss import (
    LossShaping,
    default_tail_length,
    elbo_loss,
    kl_free_bits,
    kl_standard_normal,
    loss_position_weights,
)
from sb3_hlsl.training.settings import TrainSettings

#: the paper's values, from their one home
PAPER, ARCH = TrainSettings(), HierarchyConfig()
PAIRS, BUFFER = ARCH.primitive_pairs, PAPER.bootstrap_buffer  # 20 pairs per sample, a 600-step buffer

PHI_INV_001 = -2.3263478740408408  # Phi^-1(0.01)
PHI_INV_Q1 = -1.5416531815752201  # Phi^-1(0.01 + 0.98 / 19), the second percentile


# --------------------------------------------------------------------------------------------
# 4.1 grid and selection


def test_latent_grid_values_and_row_major_order():
    grid = latent_grid(PAPER.grid_points_per_dim, ARCH.latent_dim)
    assert grid.shape == (400, 2)
    assert grid.dtype == np.float32
    np.testing.assert_allclose(grid[0], [PHI_INV_001, PHI_INV_001], rtol=1e-6)
    np.testing.assert_allclose(grid[-1], [-PHI_INV_001, -PHI_INV_001], rtol=1e-6)
    # index 1: second coordinate changes, first does not
    np.testing.assert_allclose(grid[1], [PHI_INV_001, PHI_INV_Q1], rtol=1e-6)
    # index 20: first coordinate changes, second is back at the start
    np.testing.assert_allclose(grid[20], [PHI_INV_Q1, PHI_INV_001], rtol=1e-6)
    # index = 20 a + b  ->  (v[a], v[b])
    values = grid[:20, 1]
    assert np.all(np.diff(values) > 0)
    np.testing.assert_allclose(values, -values[::-1], atol=1e-6)  # symmetric percentiles
    np.testing.assert_array_equal(grid[20 * 7 + 13], [values[7], values[13]])


def test_latent_grid_other_sizes():
    g = latent_grid(points_per_dim=10, latent_dim=3)
    assert g.shape == (1000, 3)
    np.testing.assert_array_equal(g[1, :2], g[0, :2])  # last coordinate changes fastest
    assert g[1, 2] > g[0, 2]
    one = latent_grid(points_per_dim=1, low=0.5, high=0.5, latent_dim=1)
    np.testing.assert_allclose(one, [[0.0]], atol=1e-7)


def test_length_floor_is_min_of_median_and_cap():
    assert length_floor(np.array([1, 2, 3, 100]), 50) == 2.5  # median 2.5 < cap
    assert length_floor(np.array([60, 70, 80]), 50) == 50.0  # median 70 > cap 50
    assert length_floor(np.array([400, 490, 490]), 350) == 350.0


def test_selection_weights_kl_only_and_huge_kl():
    lw = selection_log_weights(np.array([1000.0, 1001.0], dtype=np.float32))
    assert lw.dtype == np.float64
    assert np.all(np.isfinite(lw))
    # relative weight exactly e, no overflow
    assert math.isclose(math.exp(lw[1] - lw[0]), math.e, rel_tol=1e-12)
    rng = np.random.default_rng(0)
    idx = residual_resample(lw, 400, rng)
    counts = np.bincount(idx, minlength=2)
    # scaled weights 400/(1+e) = 107.58 and 292.42
    assert counts[0] in (107, 108)
    assert counts[1] in (292, 293)


def test_selection_weights_length_term():
    kl = np.zeros(5)
    lengths = np.array([10, 20, 30, 40, 100])
    # median 30 < cap 50 -> lb 30 -> excess (0, 0, 0, 10, 70) -> w = (0, 0, 0, 100, 4900)
    lw = selection_log_weights(kl, lengths, length_cap=50)
    np.testing.assert_allclose(np.exp(lw), [0, 0, 0, 100, 4900])
    assert np.all(np.isneginf(lw[:3]))
    # cap 25 < median -> lb 25 -> excess (0, 0, 5, 15, 75)
    lw = selection_log_weights(kl, lengths, length_cap=25)
    np.testing.assert_allclose(np.exp(lw), [0, 0, 25, 225, 5625])
    # KL and length multiply: KL 1000 on the last entry -> log w = 1000 + log 5625
    lw = selection_log_weights(np.array([0, 0, 0, 0, 1000.0]), lengths, length_cap=25)
    assert math.isclose(lw[4], 1000 + math.log(5625), rel_tol=1e-12)


def test_selection_weights_all_zero_length_term_falls_back_to_kl():
    kl = np.array([0.5, 1.0, 2.0])
    lengths = np.array([30, 30, 30])  # all equal and below the cap: none exceeds lb = median
    lw = selection_log_weights(kl, lengths, length_cap=50)
    np.testing.assert_allclose(lw, kl)
    # all lengths 70 at cap 50: lb = 50, so the length term (20^2 each) is NOT zero
    lw70 = selection_log_weights(kl, np.array([70, 70, 70]), length_cap=50)
    np.testing.assert_allclose(lw70, kl + 2 * math.log(20))
    # (10, 20, 20): median 20 -> only excess 0 -> fallback
    np.testing.assert_allclose(selection_log_weights(kl, np.array([10, 20, 20]), length_cap=50), kl)
    assert np.all(np.isfinite(lw))
    assert residual_resample(lw, 10, np.random.default_rng(0)).size > 0


def test_logsumexp():
    assert math.isclose(logsumexp(np.array([1000.0, 1000.0])), 1000 + math.log(2))
    assert logsumexp(np.array([-np.inf, -np.inf])) == -np.inf
    assert math.isclose(logsumexp(np.array([-np.inf, 0.0])), 0.0)


# --------------------------------------------------------------------------------------------
# 4.1 resampling


def test_residual_resample_integer_weights_give_exact_counts():
    with np.errstate(divide="ignore"):
        lw = np.log(np.array([1.0, 2.0, 0.0, 1.0]))  # scaled to 8: (2, 4, 0, 2)
    for seed in range(20):
        idx = residual_resample(lw, 8, np.random.default_rng(seed))
        np.testing.assert_array_equal(idx, [0, 0, 1, 1, 1, 1, 3, 3])
        assert idx.dtype == np.int64


def test_residual_resample_output_is_in_grid_order():
    rng = np.random.default_rng(1)
    lw = rng.normal(size=400) * 2
    for _ in range(10):
        idx = residual_resample(lw, 400, rng)
        assert np.all(np.diff(idx) >= 0)
        assert idx.size <= 400
        assert idx.min() >= 0 and idx.max() < 400


def _resample_means(lw, n_total, drop_trailing, n_draws=20000):
    rng = np.random.default_rng(123)
    counts = np.zeros(len(lw))
    sizes = np.zeros(n_draws, dtype=int)
    for k in range(n_draws):
        idx = residual_resample(lw, n_total, rng, drop_trailing=drop_trailing)
        counts += np.bincount(idx, minlength=len(lw))
        sizes[k] = idx.size
    return counts / n_draws, sizes


@pytest.mark.slow  # Monte Carlo
def test_residual_resample_expectation_close_to_weights():
    # w = (0.5, 0.5, 99) scaled to 100: floors (0, 0, 99), extras Bernoulli(0.5) on entries 0 and 1.
    lw = np.log(np.array([0.5, 0.5, 99.0]))
    means, sizes = _resample_means(lw, 100, drop_trailing=False)
    # sizes 99, 100 or 101 (both extras); the surplus case is 1/4 of the draws and drops one of
    # 101 entries uniformly, so E[c_0] = 0.5 - 0.25 * 1/101, E[c_2] = 99 - 0.25 * 99/101.
    np.testing.assert_allclose(means, [0.5 - 0.25 / 101, 0.5 - 0.25 / 101, 99 - 0.25 * 99 / 101], atol=0.02)
    assert sizes.max() == 100


@pytest.mark.slow  # Monte Carlo
def test_residual_resample_expectation_matches_weights_and_truncation_modes():
    # w = (1.5, 2.5), n_total 4: floors (1, 2), extras Bernoulli(0.5) each (independent).
    #   no extra (p 1/4): (1, 2); extra on 0: (2, 2); extra on 1: (1, 3); both (p 1/4): (2, 3), size 5
    # random drop of 1 of 5 entries: E = (2 - 2/5, 3 - 3/5) in the surplus case
    #   -> E[c] = (1/4)(1 + 2 + 1 + 1.6), (1/4)(2 + 2 + 3 + 2.4) = (1.4, 2.35)
    # trailing drop (reference): surplus case becomes (2, 2) -> E[c] = (1.5, 2.25)
    lw = np.log(np.array([1.5, 2.5]))
    means, sizes = _resample_means(lw, 4, drop_trailing=False)
    np.testing.assert_allclose(means, [1.4, 2.35], atol=0.02)
    assert set(np.unique(sizes)) == {3, 4}
    means_t, sizes_t = _resample_means(lw, 4, drop_trailing=True)
    np.testing.assert_allclose(means_t, [1.5, 2.25], atol=0.02)
    assert sizes_t.max() == 4


@pytest.mark.slow  # Monte Carlo, 20000 draws
def test_residual_resample_unbiased_extras_many_points():
    # 20 points of weight 0.3 and 2 of weight 2.0 (sum 10): the random drop only rarely binds, and
    # symmetric points must get the same expected count (no grid-order bias).
    w = np.array([0.3] * 10 + [2.0, 2.0] + [0.3] * 10)
    means, _ = _resample_means(np.log(w), 10, drop_trailing=False, n_draws=20000)
    left, right = means[:10].mean(), means[12:].mean()
    assert abs(left - right) < 0.01
    # with trailing truncation the last grid points lose more than the first ones
    means_t, _ = _resample_means(np.log(w), 10, drop_trailing=True, n_draws=20000)
    assert means_t[:10].mean() - means_t[12:].mean() > 0.02


def test_residual_resample_surplus_dropping():
    lw = np.log(np.array([1.5, 2.5]))
    seen_random, n_surplus = set(), 0
    for seed in range(200):
        u = np.random.default_rng(seed).random(2)  # the extras' uniforms (first draws)
        surplus = bool(np.all(u < 0.5 + 1e-9))
        idx = residual_resample(lw, 4, np.random.default_rng(seed))
        idx_t = residual_resample(lw, 4, np.random.default_rng(seed), drop_trailing=True)
        if surplus:
            n_surplus += 1
            assert idx.size == 4
            np.testing.assert_array_equal(idx_t, [0, 0, 1, 1])  # truncation of [0, 0, 1, 1, 1]
            seen_random.add(tuple(idx))
        else:
            np.testing.assert_array_equal(idx, idx_t)
    assert n_surplus > 20
    assert seen_random == {(0, 1, 1, 1), (0, 0, 1, 1)}  # random drop also hits grid point 0


def test_residual_resample_rejects_all_zero():
    with pytest.raises(ValueError):
        residual_resample(np.array([-np.inf, -np.inf]), 4, np.random.default_rng(0))


# --------------------------------------------------------------------------------------------
# 4.5 filtering


def test_argmax_share_cap_table():
    assert argmax_share_cap(0.0) == 0.25
    assert argmax_share_cap(0.4999) == 0.25
    assert argmax_share_cap(0.5) == 0.5
    assert argmax_share_cap(0.7499) == 0.5
    assert argmax_share_cap(0.75) == 0.75
    assert argmax_share_cap(0.8999) == 0.75
    assert argmax_share_cap(0.9) == 0.9
    assert argmax_share_cap(1.0) == 0.9


def test_ratio_rule_quarter_branch():
    # median 30, 30/70 = 0.43 -> r_max 0.25; repulsion >= 30: idx 1, 2, 3 (n_r 3);
    # argmax >= 30: idx 2, 3, 4 (n_a 3); keep min(3, floor(0.25 * 6)) = 1 longest -> idx 4
    res = ratio_rule(np.array([10, 20, 30, 40, 50]), np.array([5, 30, 35, 70, 29]), 50, 70)
    assert res.cutoff == 30.0
    np.testing.assert_array_equal(res.repulsion_keep, [1, 2, 3])
    np.testing.assert_array_equal(res.argmax_keep, [4])


def test_ratio_rule_half_branch_with_ties():
    # median 40, 40/70 = 0.57 -> 0.5; repulsion >= 40: idx 1, 2 (n_r 2); n_a 5;
    # keep floor(0.5 * 7) = 3 longest: 50 (4), 45 (3), then first of the tied 40s (0)
    res = ratio_rule(np.array([40, 40, 40, 45, 50]), np.array([39, 40, 60]), 50, 70)
    assert res.cutoff == 40.0
    np.testing.assert_array_equal(res.repulsion_keep, [1, 2])
    np.testing.assert_array_equal(res.argmax_keep, [0, 3, 4])


def test_ratio_rule_three_quarter_branch_keeps_all_argmax():
    # median 60 (linear interp. of 55, 60, 60, 70), 60/70 = 0.857 -> 0.75;
    # repulsion >= 60: idx 1, 2, 3, 5 (n_r 4); argmax >= 60: idx 1, 2, 3 (n_a 3);
    # floor(0.75 * 7) = 5 >= 3 -> all three
    res = ratio_rule(np.array([55, 60, 60, 70]), np.array([59, 60, 61, 70, 10, 65]), 50, 70)
    assert res.cutoff == 60.0
    np.testing.assert_array_equal(res.repulsion_keep, [1, 2, 3, 5])
    np.testing.assert_array_equal(res.argmax_keep, [1, 2, 3])


def test_ratio_rule_top_branch_no_repulsion():
    # median 70 -> ratio 1 -> 0.9; no repulsion; n_a 4 (idx 0-3); floor(0.9 * 4) = 3 -> idx 0, 1, 2
    res = ratio_rule(np.array([70, 70, 70, 70, 66]), np.array([]), 50, 70)
    assert res.cutoff == 70.0
    assert res.repulsion_keep.size == 0
    np.testing.assert_array_equal(res.argmax_keep, [0, 1, 2])
    # 0.9 * 10 = 9 exactly (float tolerance): n_a 10, n_r 0 -> 9 kept
    res = ratio_rule(np.full(10, 490), np.array([]), 50, 490)
    assert res.argmax_keep.size == 9


def test_ratio_rule_cap_and_percentile_interpolation():
    # median 60 capped by g = 30: ratio 0.43 -> 0.25; repulsion >= 30: idx 1, 2; n_a 4;
    # floor(0.25 * 6) = 1 -> idx 0 (all tied at 60)
    res = ratio_rule(np.array([60, 60, 60, 60]), np.array([29, 30, 45]), 50, 70, cap=30)
    assert res.cutoff == 30.0
    np.testing.assert_array_equal(res.repulsion_keep, [1, 2])
    np.testing.assert_array_equal(res.argmax_keep, [0])
    # 80th percentile of (10, 20, 30, 40): position 0.8 * 3 = 2.4 -> 30 + 0.4 * 10 = 34
    res = ratio_rule(np.array([10, 20, 30, 40]), np.array([34, 33]), 80, 70)
    assert math.isclose(res.cutoff, 34.0)
    np.testing.assert_array_equal(res.repulsion_keep, [0])
    # n_a 1, n_r 1, ratio 0.49 -> floor(0.25 * 2) = 0 argmax kept
    assert res.argmax_keep.size == 0
    # the cutoff uses ARGMAX lengths only: very long repulsion does not move it
    res = ratio_rule(np.array([10, 20, 30, 40]), np.full(50, 70), 80, 70)
    assert math.isclose(res.cutoff, 34.0)


def test_percentile_filter():
    lengths = np.array([10, 20, 30, 30, 40])
    res = percentile_filter(lengths, 50)
    assert res.cutoff == 30.0
    np.testing.assert_array_equal(res.argmax_keep, [2, 3, 4])  # >= median: ties keep more
    assert res.repulsion_keep.size == 0
    res = percentile_filter(lengths, 50, cap=15)
    assert res.cutoff == 15.0
    np.testing.assert_array_equal(res.argmax_keep, [1, 2, 3, 4])
    res = percentile_filter(lengths, 80)  # position 3.2 -> 30 + 0.2 * 10 = 32
    assert math.isclose(res.cutoff, 32.0)
    np.testing.assert_array_equal(res.argmax_keep, [4])


def test_split_ties_orders_only_equal_lengths_so_a_median_cut_keeps_half():
    rng = np.random.default_rng(0)
    lengths = np.array([10, 20, 30, 30, 30, 40])
    assert len(percentile_filter(lengths, 50).argmax_keep) == 4  # ">=" the median keeps every 30
    split = split_ties(lengths, rng)
    np.testing.assert_array_equal(np.floor(split), lengths)  # never reorders different lengths
    kept = percentile_filter(split, 50).argmax_keep
    assert 5 in kept and len(kept) == 3 and len(set(kept) & {2, 3, 4}) == 2  # the top half: two of the 30s
    # No early ends (every trajectory lasts the horizon): ">=" keeps all, split keeps the top half.
    tied = np.full(400, 70)
    assert len(percentile_filter(tied, 50).argmax_keep) == 400
    assert len(percentile_filter(split_ties(tied, rng), 50).argmax_keep) == 200
    with pytest.raises(ValueError, match="whole step counts"):
        split_ties(np.array([1.5, 2.0]), rng)


def _tied_level_batch(n: int, n_variants: int, n_rep: int, length: int) -> tuple[TrajectoryBatch, SetLayout]:
    layout = SetLayout(n_variants, n_rep)
    rows = n * n_variants * layout.sets_per_variant
    return TrajectoryBatch(
        observations=torch.zeros(rows, length, 2), actions=torch.zeros(rows, length, 1),
        probs=torch.zeros(rows, length, 1), lengths=torch.full((rows,), length), level=2,
        source=torch.arange(n_variants * layout.sets_per_variant).repeat_interleave(n),
    ), layout


@pytest.mark.parametrize("ratio", [False, True])
def test_split_ties_halves_a_level_iteration_without_early_ends_and_keep_draws_nothing(ratio: bool):
    n_rep = 3 if ratio else 0
    batch, layout = _tied_level_batch(40, 2, n_rep, 70)
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    kept_all, _ = filter_level_sets(batch, layout, ratio, 70, 50, 80, ties="keep", rng=rng)
    assert len(kept_all.lengths) == len(batch.lengths)  # the reference keeps every tie
    assert rng.bit_generator.state == state  # and draws nothing: Discrete runs stay bit-identical
    kept, info = filter_level_sets(batch, layout, ratio, 70, 50, 80, ties="split", rng=rng)
    src = kept.source.numpy()
    per_set = np.bincount(src, minlength=2 * layout.sets_per_variant)
    # from reset: the top half of the argmax set, and about half of each repulsion set (cut at the
    # argmax median); the warm-up variant's 80th percentile is capped by that median: about half
    assert per_set[0] == 20
    assert 12 <= per_set[layout.sets_per_variant] <= 28
    if ratio:
        assert 30 <= per_set[1:layout.sets_per_variant].sum() <= 90
    assert info["argmax_median_length"] == 70.0 and info["kept_mean_length"] == 70.0  # raw lengths in the logs
    with pytest.raises(ValueError, match="needs an rng"):
        filter_level_sets(batch, layout, ratio, 70, 50, 80, ties="split")
    with pytest.raises(ValueError, match="ties must be one of"):
        filter_level_sets(batch, layout, ratio, 70, 50, 80, ties="half")  # type: ignore[arg-type]


def test_length_ties_default_splits_for_box_actions_and_keeps_for_discrete():
    assert TrainSettings().resolved_length_ties(continuous=True) == "split"
    assert TrainSettings().resolved_length_ties(continuous=False) == "keep"
    assert TrainSettings(length_ties="keep").resolved_length_ties(continuous=True) == "keep"
    with pytest.raises(ValueError, match="length_ties must be None, 'keep' or 'split'"):
        TrainSettings(length_ties="half")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# 4.2 repulsion labels and bootstrap positions

# confidences by ascending rank (20 values, strictly increasing), with near-ties at ranks 6 and 10
_CONF_BY_RANK = np.array(
    [
        *(0.50, 0.52, 0.54, 0.56, 0.58, 0.60, 0.6395, 0.64, 0.66, 0.68, 0.6805, 0.682),
        *(0.74, 0.76, 0.78, 0.80, 0.82, 0.84, 0.86, 0.88),
    ]
)


def test_repulsion_ranks():
    """The three sets flip the ascending-confidence ranks 7-9 / 3-6 / 0-2 (docs/algorithm.md, section 3.2).

    So together they flip each of the 10 LEAST confident of 20 pairs exactly once and never one of
    the 10 most confident; "high" is the most confident of them. The confidences are 20 distinct
    values 0.02 apart (no ties within the 1e-3 band), shuffled so position and rank differ.
    """
    conf_by_rank = 0.5 + 0.02 * np.arange(20)
    perm = np.random.default_rng(0).permutation(20)  # pair i has rank perm[i]
    conf = conf_by_rank[perm][None, :]  # (1, 20)
    flipped_ranks = {}
    for name in ("low", "mid", "high"):
        mask = confidence_band_mask(conf, *REPULSION_RANKS[name])[0]
        flipped_ranks[name] = sorted(perm[mask].tolist())
    assert flipped_ranks == {"low": [0, 1, 2], "mid": [3, 4, 5, 6], "high": [7, 8, 9]}


@pytest.mark.parametrize(
    ("name", "expected_ranks"),
    [
        # band [0.64 - 1e-3, 0.68 + 1e-3] -> ranks 6 (0.6395) and 10 (0.6805) join 7-9; 0.682 not
        ("high", [6, 7, 8, 9, 10]),
        # band [0.559, 0.6405] -> ranks 3-6 and rank 7 (0.64)
        ("mid", [3, 4, 5, 6, 7]),
        # band [0.499, 0.541] -> ranks 0-2
        ("low", [0, 1, 2]),
    ],
)
def test_confidence_band_mask(name, expected_ranks):
    perm = np.random.default_rng(5).permutation(20)
    conf = np.stack([_CONF_BY_RANK[perm], _CONF_BY_RANK[::-1]])  # (2, 20), two orders
    lo, hi = REPULSION_RANKS[name]
    mask = confidence_band_mask(conf, lo, hi)
    assert mask.shape == (2, 20) and mask.dtype == bool
    expected = np.isin(conf, _CONF_BY_RANK[expected_ranks])
    np.testing.assert_array_equal(mask, expected)


def test_confidence_band_mask_all_tied():
    # a very confident primitive: all probabilities within 1e-3 -> everything is flipped (6.f)
    conf = np.full((1, 20), 0.9999)
    conf[0, ::2] = 0.9995
    assert confidence_band_mask(conf, 7, 9).all()


def test_edge_flip_mask_with_and_without_cap():
    n_edge = np.array([0, 6, 24])
    capped = edge_flip_mask(n_edge, PAIRS)
    assert capped.shape == (3, 20)
    np.testing.assert_array_equal(capped.sum(axis=1), [0, 6, 10])
    assert capped[1, :6].all() and not capped[1, 6:].any()
    assert capped[2, :10].all() and not capped[2, 10:].any()
    ref = edge_flip_mask(n_edge, PAIRS, cap=None)  # bug b: all 20 flipped with >= 10 falls
    np.testing.assert_array_equal(ref.sum(axis=1), [0, 6, 20])
    np.testing.assert_array_equal(edge_flip_mask(np.array([12]), PAIRS, cap=None)[0], np.arange(20) < 12)


def test_flip_actions_two_actions():
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 2, size=(3, 20))
    before = actions.copy()
    flip = rng.random((3, 20)) < 0.4
    out = flip_actions(actions, flip, 2, rng)
    np.testing.assert_array_equal(actions, before)  # input untouched
    np.testing.assert_array_equal(out[flip], 1 - actions[flip])
    np.testing.assert_array_equal(out[~flip], actions[~flip])
    assert out.dtype == actions.dtype


def test_flip_actions_many_actions_uniform_over_others():
    rng = np.random.default_rng(1)
    actions = np.zeros((1, 6000), dtype=np.int64)
    flip = np.ones_like(actions, dtype=bool)
    flip[0, :1000] = False
    out = flip_actions(actions, flip, 3, rng)
    assert (out[0, :1000] == 0).all()
    flipped = out[0, 1000:]
    assert (flipped != 0).all()
    share_1 = np.mean(flipped == 1)
    assert abs(share_1 - 0.5) < 0.03


def test_bootstrap_positions_no_ends():
    positions, n_edge = bootstrap_positions([np.array([], dtype=np.int64)], BUFFER, rng=np.random.default_rng(7))
    assert positions.shape == (1, 20) and positions.dtype == np.int64
    np.testing.assert_array_equal(n_edge, [0])
    ref = np.random.default_rng(7)
    padding = ref.integers(0, 600, size=10)
    random_slots = ref.integers(0, 600, size=10)
    np.testing.assert_array_equal(positions[0, :10], padding)
    np.testing.assert_array_equal(positions[0, 10:], random_slots)
    assert not edge_flip_mask(n_edge, PAIRS).any()


def test_bootstrap_positions_three_and_twelve_ends():
    ends3 = np.array([3, 100, 599])
    ends12 = np.arange(10, 130, 10)  # 10, 20, ..., 120
    positions, n_edge = bootstrap_positions([ends3, ends12], BUFFER, rng=np.random.default_rng(3))
    assert positions.shape == (2, 20)
    np.testing.assert_array_equal(n_edge, [6, 24])
    # 3 ends: [max(E-7,0), max(E-1,0)] = [0, 2], [93, 99], [592, 598], then 4 random padding slots
    np.testing.assert_array_equal(positions[0, :6], [0, 2, 93, 99, 592, 598])
    ref = np.random.default_rng(3)
    padding = ref.integers(0, 600, size=10)
    np.testing.assert_array_equal(positions[0, 6:10], padding[:4])
    np.testing.assert_array_equal(positions[0, 10:], ref.integers(0, 600, size=10))
    # 12 ends: only the first 5 ends fit into the 10 edge slots
    np.testing.assert_array_equal(positions[1, :10], [3, 9, 13, 19, 23, 29, 33, 39, 43, 49])
    assert ((positions >= 0) & (positions < 600)).all()
    # capped edge flips cover exactly the real edge slots; the reference flips all 20
    mask = edge_flip_mask(n_edge, PAIRS)
    np.testing.assert_array_equal(mask.sum(axis=1), [6, 10])
    assert edge_flip_mask(n_edge, PAIRS, cap=None)[1].all()


def test_bootstrap_positions_rejects_out_of_buffer_end():
    with pytest.raises(ValueError):
        bootstrap_positions([np.array([600])], BUFFER, rng=np.random.default_rng(0))


# --------------------------------------------------------------------------------------------
# 4.7 beta


def test_logistic_beta_values():
    assert math.isclose(logistic_beta(0, 100), 1 / (1 + math.exp(6)))  # ~0.0025
    assert math.isclose(logistic_beta(0, 100), 0.0024726, rel_tol=1e-4)
    assert math.isclose(logistic_beta(50, 100), 0.5)
    assert math.isclose(logistic_beta(100, 100), 0.9975274, rel_tol=1e-6)
    # independent of the schedule length
    assert math.isclose(logistic_beta(0, 7), logistic_beta(0, 1000))
    arr = logistic_beta(np.array([0, 5, 10]), 10)
    assert isinstance(arr, np.ndarray) and arr.shape == (3,)
    assert np.all(np.diff(arr) > 0)
    assert isinstance(logistic_beta(3, 10), float)


def test_beta_schedule_modes():
    sched = BetaSchedule("logistic", total_steps=40)
    assert math.isclose(sched(20), 0.5)
    assert sched(0) < 0.003
    assert BetaSchedule("const")(0) == 1.0
    assert BetaSchedule("const")(12345) == 1.0
    assert BetaSchedule("const", target=0.5)(3) == 0.5
    # 17 samples, batch 8 -> 3 batches; 5 epochs -> 15 steps
    s = BetaSchedule.for_training(17, epochs=5, batch_size=PAPER.batch_size)
    assert s.total_steps == 15
    assert math.isclose(s(7), 1 / (1 + math.exp(-12 / 15 * (7 - 7.5))))
    with pytest.raises(ValueError):
        BetaSchedule("logistic")
    with pytest.raises(ValueError):
        BetaSchedule("cosine", total_steps=3)  # type: ignore[arg-type]


def test_n_batches():
    assert n_batches(16, 8) == 2
    assert n_batches(17, 8) == 3
    assert n_batches(1, 8) == 1
    assert n_batches(0, 8) == 0
    assert n_batches(10, batch_size=3) == 4


# --------------------------------------------------------------------------------------------
# 4.6 loss


def test_default_tail_length():
    assert default_tail_length(1) == 0
    assert default_tail_length(2) == 7
    assert default_tail_length(3) == 25
    assert default_tail_length(4) == 25
    with pytest.raises(ValueError):
        default_tail_length(0)


def test_position_weights_primitive_level():
    normal, tail = loss_position_weights(None, 20, 0, True)
    assert normal.shape == (1, 20) and tail.shape == (1, 20)
    assert (normal == 1).all() and (tail == 0).all()


def test_position_weights_tail_positions():
    # horizon 10, tail 3
    lengths = torch.tensor([6, 10, 2, 1])
    normal, tail = loss_position_weights(lengths, 10, 3, True)
    assert normal.shape == (4, 10) and normal.dtype == torch.float32
    expected_normal = torch.tensor(
        [
            [1, 1, 1, 0, 0, 0, 0, 0, 0, 0],  # L 6 < 10: positions 3-5 are tail, 6-9 padding
            [1, 1, 1, 1, 1, 1, 1, 1, 1, 1],  # L == horizon: no tail
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0],  # L 2 < tail 3: tail [0, 2)
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0],  # L 1: tail [0, 1)
        ],
        dtype=torch.float32,
    )
    expected_tail = torch.tensor(
        [
            [0, 0, 0, 1, 1, 1, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
            [1, 1, 0, 0, 0, 0, 0, 0, 0, 0],
            [1, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        ],
        dtype=torch.float32,
    )
    torch.testing.assert_close(normal, expected_normal)
    torch.testing.assert_close(tail, expected_tail)


def test_position_weights_padding_bug_a_mode():
    lengths = torch.tensor([6, 10, 1])
    normal, tail = loss_position_weights(lengths, 10, 3, mask_padding=False)
    # padding enters with normal weight; tail unchanged
    torch.testing.assert_close(normal[0], torch.tensor([1, 1, 1, 0, 0, 0, 1, 1, 1, 1], dtype=torch.float32))
    torch.testing.assert_close(normal[1], torch.ones(10))
    torch.testing.assert_close(normal[2], torch.tensor([0] + [1] * 9, dtype=torch.float32))
    torch.testing.assert_close(tail[0], torch.tensor([0, 0, 0, 1, 1, 1, 0, 0, 0, 0], dtype=torch.float32))
    # masked mode: padded positions carry no weight at all
    n_m, t_m = loss_position_weights(lengths, 10, 3, True)
    assert ((n_m + t_m)[0, 6:] == 0).all()
    assert ((n_m + t_m)[2, 1:] == 0).all()
    assert ((normal + tail) <= 1).all()


def test_position_weights_level_sizes():
    normal, tail = loss_position_weights(torch.tensor([100, 490]), 490, default_tail_length(3), True)
    assert tail[0].sum() == 25 and tail[0, 75:100].all()
    assert normal[0].sum() == 75
    assert tail[1].sum() == 0 and normal[1].sum() == 490
    with pytest.raises(ValueError):
        loss_position_weights(torch.tensor([71]), 70, 7, True)


def test_elbo_loss_hand_example():
    p = torch.tensor([[0.5, 0.25, 0.8], [0.9, 0.1, 1.0]], dtype=torch.float64)
    log_prob = torch.log(p).float().requires_grad_(True)
    normal_w = torch.tensor([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    tail_w = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    kl = torch.tensor([1.0, 3.0])
    terms = elbo_loss(log_prob, normal_w, tail_w, kl, beta=0.5)
    nll = -(math.log(0.5 + 1e-6) + math.log(0.25 + 1e-6) + math.log(0.9 + 1e-6))
    unl = -math.log(1 - 0.8 + 1e-6)
    assert terms.total.dtype == torch.float64
    assert math.isclose(terms.nll.item(), nll, rel_tol=1e-6)
    assert math.isclose(terms.unlikelihood.item(), unl, rel_tol=1e-5)
    assert math.isclose(terms.reconstruction.item(), nll + unl, rel_tol=1e-6)
    assert math.isclose(terms.kl.item(), 4.0)
    assert math.isclose(terms.total.item(), nll + unl + 0.5 * 4.0, rel_tol=1e-6)
    terms.total.backward()
    assert log_prob.grad is not None
    # d/dlp of -log(p + eps) = -p / (p + eps); masked positions get no gradient
    assert math.isclose(log_prob.grad[0, 0].item(), -0.5 / (0.5 + 1e-6), rel_tol=1e-5)
    assert log_prob.grad[1, 1].item() == 0.0 and log_prob.grad[1, 2].item() == 0.0


def test_elbo_loss_broadcast_primitive_weights_and_certain_actions():
    log_prob = torch.zeros(4, 20)  # p = 1 everywhere
    normal, tail = loss_position_weights(None, 20, 0, True)
    terms = elbo_loss(log_prob, normal, tail, torch.zeros(4), beta=1.0)
    assert math.isclose(terms.total.item(), -80 * math.log(1 + 1e-6), rel_tol=1e-9)
    # a fully confident wrong tail label stays finite: -log(1e-6)
    terms = elbo_loss(torch.zeros(1, 1), torch.zeros(1, 1), torch.ones(1, 1), torch.zeros(1), beta=1.0)
    assert math.isclose(terms.unlikelihood.item(), -math.log(1e-6), rel_tol=1e-9)


def test_kl_standard_normal():
    mu = torch.tensor([[0.0, 0.0], [1.0, 2.0], [0.0, 0.0]])
    logvar = torch.tensor([[0.0, 0.0], [0.0, 0.0], [math.log(2.0), 0.0]])
    kl = kl_standard_normal(mu, logvar)
    assert kl.shape == (3,)
    torch.testing.assert_close(kl, torch.tensor([0.0, 2.5, 0.5 * (1 - math.log(2.0))]))


def test_free_bits_floor_each_dimension_and_zero_is_the_reference():
    mu = torch.tensor([[0.0, 0.0], [1.0, 2.0], [0.0, 0.5]], requires_grad=True)
    logvar = torch.zeros(3, 2)
    # per-dimension KLs: [0, 0], [0.5, 2.0], [0, 0.125]
    kl = kl_free_bits(mu, logvar, 1.0)
    torch.testing.assert_close(kl, torch.tensor([2.0, 3.0, 2.0]))  # every dimension counts >= 1 nat
    kl.sum().backward()
    assert mu.grad is not None
    torch.testing.assert_close(mu.grad, torch.tensor([[0.0, 0.0], [0.0, 2.0], [0.0, 0.0]]))  # no pull below the floor
    same = kl_free_bits(mu.detach(), logvar, 0.0)
    assert torch.equal(same, kl_standard_normal(mu.detach(), logvar))
    assert LossShaping().free_bits == 0.0  # the paper's ELBO: KL tolerance 0


def test_random_actions_default_holds_for_box_actions_and_draws_afresh_for_discrete():
    assert TrainSettings().resolved_random_actions(continuous=True) == "held"
    assert TrainSettings().resolved_random_actions(continuous=False) == "uniform"
    assert TrainSettings(random_actions="uniform").resolved_random_actions(continuous=True) == "uniform"
    with pytest.raises(ValueError, match="random_actions must be None, 'uniform' or 'held'"):
        TrainSettings(random_actions="pink")  # type: ignore[arg-type]

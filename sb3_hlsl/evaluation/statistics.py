"""Exact permutation tests that compare two groups of training runs, one value per run and metric.

A group is a set of runs of one configuration (one code path, one option value), each run
summarised by one number per metric (a success rate, a travel range, ...). Runs of a chaotic
training schedule cannot be compared one against one; these tests compare the two groups as
samples, by permuting the group labels:

- **location**: the Mann-Whitney rank sum of the second group (mid-ranks for ties), two-sided;
- **spread**: the Brown-Forsythe statistic, the mean absolute deviation from each group's own
  median, second group minus first, two-sided;
- **range count**: how many values of the second group lie outside the first group's
  ``[min, max]``, one-sided (more is more extreme). For continuous values and exchangeable runs
  the expected count is ``2 k / (n + 1)`` for ``k`` new values against ``n`` old ones
  (:func:`expected_outside`).

Every p-value is the share of label splits (with ``k`` of the pooled values labelled "new")
whose statistic is at least as extreme as the observed one. The splits are all ``C(n + k, k)``
of them up to ``exhaustive_limit``, else ``random_splits`` uniformly random ones.
:func:`holm` corrects a family of p-values; :func:`compare_groups` runs the tests for several
metrics and corrects the location and spread p-values together.

A test that does not reject does not show that two groups are equal: it bounds how large a
difference these runs could hide.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "EXHAUSTIVE_LIMIT",
    "RANDOM_SPLITS",
    "GroupMetrics",
    "brown_forsythe",
    "compare_groups",
    "comparison_markdown",
    "expected_outside",
    "holm",
    "label_splits",
    "midranks",
    "permutation_tests",
    "rank_sum_p",
]

#: the largest number of label splits enumerated exhaustively
EXHAUSTIVE_LIMIT = 500_000
#: the number of random label splits drawn above :data:`EXHAUSTIVE_LIMIT`
RANDOM_SPLITS = 200_000

#: a group's values per run: {run seed: {level: {metric key: value}}}
GroupMetrics = Mapping[int, Mapping[str, Mapping[str, float]]]


def label_splits(
    n: int,
    k: int,
    rng: np.random.Generator,
    *,
    exhaustive_limit: int = EXHAUSTIVE_LIMIT,
    random_splits: int = RANDOM_SPLITS,
) -> np.ndarray:
    """Boolean masks of shape ``(S, n)``, each row a split that labels ``k`` of ``n`` values "new".

    :param n: the number of pooled values.
    :param k: the size of the "new" group.
    :param rng: draws the random splits (unused when the splits are enumerated).
    :param exhaustive_limit: enumerate every split (``S = C(n, k)``, in ``itertools.combinations``
        order) when there are at most this many.
    :param random_splits: otherwise draw this many uniformly random splits (``S = random_splits``).
    """
    total = math.comb(n, k)
    if total <= exhaustive_limit:
        masks = np.zeros((total, n), dtype=bool)
        for row, chosen in enumerate(itertools.combinations(range(n), k)):
            masks[row, list(chosen)] = True
        return masks
    order = np.argsort(rng.random((random_splits, n)), axis=1)
    masks = np.zeros((random_splits, n), dtype=bool)
    np.put_along_axis(masks, order[:, :k], True, axis=1)
    return masks


def midranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n of ``values`` in ascending order; tied values share the mean of their ranks."""
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    sorted_values = values[order]
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and sorted_values[j + 1] == sorted_values[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def brown_forsythe(values: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """The Brown-Forsythe spread statistic of every split, shape ``(S,)``.

    For a split, the mean of ``|x - median|`` over the "new" values (``masks`` True) around their
    own median, minus the same over the other values around theirs. Every row of ``masks`` must
    label the same number of values "new".
    """
    every = np.broadcast_to(values, masks.shape)
    k = int(masks[0].sum())
    new = every[masks].reshape(len(masks), k)  # (S, k), each row in its original order
    old = every[~masks].reshape(len(masks), len(values) - k)
    deviation = [np.abs(g - np.median(g, axis=1, keepdims=True)).mean(axis=1) for g in (new, old)]
    return deviation[0] - deviation[1]


def permutation_tests(
    old: np.ndarray,
    new: np.ndarray,
    rng: np.random.Generator,
    *,
    exhaustive_limit: int = EXHAUSTIVE_LIMIT,
    random_splits: int = RANDOM_SPLITS,
) -> dict[str, float]:
    """The location, spread and range-count tests of ``new`` against ``old`` (see the module docstring).

    :param old: the first group's values, one per run.
    :param new: the second group's values, one per run.
    :param rng: draws the random splits when they are not enumerated.
    :return: ``p_location`` (two-sided, rank sum), ``p_spread`` (two-sided, Brown-Forsythe),
        ``outside`` (the observed number of ``new`` values outside ``[min(old), max(old)]``) and
        ``p_outside`` (one-sided: the share of splits with at least as many outside).
    """
    pooled = np.concatenate([old, new])
    masks = label_splits(len(pooled), len(new), rng, exhaustive_limit=exhaustive_limit,
                         random_splits=random_splits)
    observed = np.zeros(len(pooled), dtype=bool)
    observed[len(old):] = True
    masks = np.vstack([observed[None], masks])  # row 0 is the real labelling

    ranks = midranks(pooled)
    rank_sum = masks @ ranks
    centre = len(new) * (len(pooled) + 1) / 2
    p_location = float(np.mean(np.abs(rank_sum[1:] - centre) >= abs(rank_sum[0] - centre) - 1e-9))

    spread = brown_forsythe(pooled, masks)
    p_spread = float(np.mean(np.abs(spread[1:]) >= abs(spread[0]) - 1e-12))

    big = np.where(masks, -np.inf, pooled)  # the old group's values per split
    small = np.where(masks, np.inf, pooled)
    old_max, old_min = big.max(axis=1, keepdims=True), small.min(axis=1, keepdims=True)
    outside = (masks & ((pooled > old_max) | (pooled < old_min))).sum(axis=1)
    p_outside = float(np.mean(outside[1:] >= outside[0]))
    return {"p_location": p_location, "p_spread": p_spread, "outside": int(outside[0]), "p_outside": p_outside}


def rank_sum_p(
    old: np.ndarray,
    new: np.ndarray,
    rng: np.random.Generator | None = None,
    *,
    exhaustive_limit: int = EXHAUSTIVE_LIMIT,
    random_splits: int = RANDOM_SPLITS,
) -> tuple[float, float]:
    """``(one-sided p, two-sided p)`` of the permutation rank-sum test of ``new`` against ``old``.

    One-sided: the share of splits whose "new" rank sum is at least the observed one (``new``
    larger). Two-sided: the share whose rank sum lies at least as far from its mean
    ``k (n + k + 1) / 2`` as the observed one. ``rng`` defaults to ``np.random.default_rng(0)``.
    """
    pooled = np.concatenate([old, new])
    masks = label_splits(len(pooled), len(new), np.random.default_rng(0) if rng is None else rng,
                         exhaustive_limit=exhaustive_limit, random_splits=random_splits)
    ranks = midranks(pooled)
    observed = ranks[len(old):].sum()
    sums = masks @ ranks
    centre = len(new) * (len(pooled) + 1) / 2
    return (float(np.mean(sums >= observed - 1e-9)),
            float(np.mean(np.abs(sums - centre) >= abs(observed - centre) - 1e-9)))


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given.

    With the p-values sorted ascending as ``p_(1) <= ... <= p_(m)``, the adjusted ``p_(i)`` is
    ``max_{j <= i} min(1, (m - j + 1) p_(j))``; rejecting every adjusted p-value below ``alpha``
    keeps the family-wise error rate at ``alpha``.
    """
    order = np.argsort(p_values)
    adjusted = np.empty(len(p_values))
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (len(p_values) - rank) * p_values[index]))
        adjusted[index] = running
    return adjusted.tolist()


def expected_outside(n_old: int, n_new: int) -> float:
    """The expected number of ``n_new`` values outside the range of ``n_old`` exchangeable continuous ones.

    Each new value is outside ``[min, max]`` of the old values with probability ``2 / (n_old + 1)``.
    """
    return 2 * n_new / (n_old + 1)


def compare_groups(
    old: GroupMetrics,
    new: GroupMetrics,
    metrics: Sequence[tuple[str, str, str]],
    seed: int = 0,
    alpha: float = 0.05,
) -> dict[str, Any]:
    """Run :func:`permutation_tests` on every metric and Holm-correct location and spread together.

    :param old: the first group, ``{run seed: {level: {key: value}}}``.
    :param new: the second group, in the same form.
    :param metrics: ``(name, level, key)`` per metric: the value of a run is ``group[seed][level][key]``.
    :param seed: seeds the generator of the random splits.
    :param alpha: the family-wise level of ``rejected``.
    :return: ``old_seeds`` and ``new_seeds`` (sorted), ``rows`` (one dict per metric: its values
        in seed order, medians, ranges, ``expected_outside``, the tests' results and the Holm-adjusted
        ``p_location_holm`` and ``p_spread_holm``), ``alpha`` and ``rejected`` (the names of the
        metrics whose smaller adjusted p-value is below ``alpha``).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for name, level, key in metrics:
        a = np.array([old[s][level][key] for s in sorted(old)], dtype=float)
        b = np.array([new[s][level][key] for s in sorted(new)], dtype=float)
        row: dict[str, Any] = {
            "metric": name, "old": a.tolist(), "new": b.tolist(),
            "old_median": float(np.median(a)), "new_median": float(np.median(b)),
            "old_range": [float(a.min()), float(a.max())], "new_range": [float(b.min()), float(b.max())],
            "expected_outside": expected_outside(len(a), len(b)),
        }
        row.update(permutation_tests(a, b, rng))
        rows.append(row)
    adjusted = holm([r["p_location"] for r in rows] + [r["p_spread"] for r in rows])
    for i, row in enumerate(rows):
        row["p_location_holm"], row["p_spread_holm"] = adjusted[i], adjusted[len(rows) + i]
    return {"old_seeds": sorted(old), "new_seeds": sorted(new), "rows": rows, "alpha": alpha,
            "rejected": [r["metric"] for r in rows if min(r["p_location_holm"], r["p_spread_holm"]) < alpha]}


def _format(metric: str, x: float) -> str:
    return f"{x:.1%}" if "success" in metric else f"{x:.1f}"


def comparison_markdown(result: Mapping[str, Any]) -> str:
    """A markdown table of a :func:`compare_groups` result, one row per metric, and the rejected metrics.

    Metrics whose name contains "success" are printed as percentages, the others with one decimal.
    """
    lines = [f"old seeds {result['old_seeds']}, new seeds {result['new_seeds']}", "",
             "| metric | old median [min, max] | new median [min, max] | p location (Holm) | "
             "p spread (Holm) | new outside old range (expected if unchanged) | p |",
             "|---|---|---|---:|---:|---:|---:|"]
    for r in result["rows"]:
        m = r["metric"]
        lines.append(
            f"| {m} | {_format(m, r['old_median'])} [{_format(m, r['old_range'][0])}, "
            f"{_format(m, r['old_range'][1])}] | "
            f"{_format(m, r['new_median'])} [{_format(m, r['new_range'][0])}, {_format(m, r['new_range'][1])}] | "
            f"{r['p_location']:.3f} ({r['p_location_holm']:.3f}) | {r['p_spread']:.3f} ({r['p_spread_holm']:.3f}) | "
            f"{r['outside']} of {len(r['new'])} ({r['expected_outside']:.1f}) | {r['p_outside']:.3f} |")
    verdict = ", ".join(result["rejected"]) or "none"
    alpha = result.get("alpha", 0.05)
    lines += ["", f"Rejected at family-wise {alpha:.0%} (Holm over location and spread): {verdict}."]
    return "\n".join(lines)

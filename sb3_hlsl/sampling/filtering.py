"""Length filtering of level-2/3 training data (docs/algorithm.md, section 3.3).

Level-2/3 skills are trained only on trajectories that keep the pole up for long enough.
During the "logistic" (repulsion) iterations the argmax trajectories are mixed with repulsion
trajectories (rollouts in which sub-skills were randomly replaced); the *ratio rule* decides how
many of each to keep.  When the argmax trajectories are still short (the skill is poor), the
allowed argmax share is small, so relatively more (exploratory) repulsion data is used.

All functions return *indices* into their inputs, so the caller can filter any parallel arrays
(states, actions, lengths) with them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.level_sets import SetLayout

__all__ = [
    "LENGTH_TIES", "FilterResult", "LengthTies", "argmax_share_cap", "filter_level_sets", "percentile_filter",
    "ratio_rule", "split_ties",
]

#: how a length filter treats trajectories whose length equals the cutoff (TrainSettings.length_ties)
LengthTies = Literal["keep", "split"]
LENGTH_TIES: tuple[LengthTies, ...] = ("keep", "split")

# Tolerance for floor(r_max * n): r_max = 0.9 is not exact in binary, so e.g. 0.9 * n could land a
# hair below an integer; the rule is meant in exact arithmetic.
_FLOOR_EPS = 1e-9


@dataclass(frozen=True)
class FilterResult:
    """Outcome of a length filter.

    :param argmax_keep: (K_a,) int64 indices into the argmax lengths that are kept, ascending.
    :param repulsion_keep: (K_r,) int64 indices into the repulsion lengths that are kept, ascending
        (empty for :func:`percentile_filter`).
    :param cutoff: the length threshold actually applied (after the cap).
    """

    argmax_keep: np.ndarray
    repulsion_keep: np.ndarray
    cutoff: float


def argmax_share_cap(ratio: float) -> float:
    """Maximum share of argmax trajectories in the filtered set, given ``ratio = cutoff / horizon``.

    The r_max table of docs/algorithm.md, section 3.3: 0.25 if ratio < 0.5; 0.5 if < 0.75;
    0.75 if < 0.9; else 0.9.
    """
    if ratio < 0.5:
        return 0.25
    if ratio < 0.75:
        return 0.5
    if ratio < 0.9:
        return 0.75
    return 0.9


def _as_lengths(lengths: np.ndarray) -> np.ndarray:
    return np.asarray(lengths, dtype=np.float64).reshape(-1)


def split_ties(lengths: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Lengths with their ties broken at random: each plus its own uniform draw in [0, 1).

    Lengths are whole step counts, so the added fraction never reorders two different lengths; it
    only orders equal ones. A percentile cut of the result keeps the share the percentile names
    (the paper's "top half by length"), where the reference's ``>=`` on the raw lengths keeps every
    trajectory tied at the cutoff. That matters where lengths tie en masse: in envs with no early
    ends every trajectory lasts the horizon, and ``>=`` the median keeps them all.
    """
    a = _as_lengths(lengths)
    if np.any(a != np.round(a)):
        raise ValueError("split_ties needs whole step counts as lengths")
    return a + rng.random(a.shape)


def ratio_rule(
    argmax_lengths: np.ndarray,
    repulsion_lengths: np.ndarray,
    percentile: float,
    horizon: int,
    cap: float | None = None,
) -> FilterResult:
    """Argmax-vs-repulsion ratio rule (docs/algorithm.md, section 3.3).

    1. ``cutoff`` = ``percentile``-th percentile (numpy linear interpolation) of the ARGMAX
       lengths only, then ``min(cutoff, cap)`` if a cap is given (the warm-up variants at level 2
       use the 80th percentile capped by the from-reset median ``g``).
    2. ``r_max = argmax_share_cap(cutoff / horizon)``.
    3. Keep every repulsion trajectory with length >= cutoff (``n_r``).
    4. Of the ``n_a`` argmax trajectories with length >= cutoff keep the
       ``min(n_a, floor(r_max * (n_a + n_r)))`` LONGEST; ties are broken by the lower index
       (stable sort by descending length), so the result is deterministic.

    :param argmax_lengths: (N_a,) lengths of the argmax trajectories (must be non-empty).
    :param repulsion_lengths: (N_r,) lengths of the repulsion trajectories (may be empty).
    :param percentile: in [0, 100] (50 from reset, 80 for the warm-up variants).
    :param horizon: full trajectory length M (70 at level 2, 490 at level 3).
    :param cap: optional upper bound ``g`` on the cutoff.
    """
    a = _as_lengths(argmax_lengths)  # (N_a,)
    r = _as_lengths(repulsion_lengths)  # (N_r,)
    if a.size == 0:
        raise ValueError("ratio_rule needs at least one argmax trajectory")
    if horizon <= 0:
        raise ValueError(f"horizon must be positive, got {horizon}")
    cutoff = float(np.percentile(a, percentile))
    if cap is not None:
        cutoff = min(cutoff, float(cap))
    r_max = argmax_share_cap(cutoff / horizon)

    repulsion_keep = np.flatnonzero(r >= cutoff).astype(np.int64)  # (n_r,)
    candidates = np.flatnonzero(a >= cutoff).astype(np.int64)  # (n_a,)
    n_a, n_r = candidates.size, repulsion_keep.size
    n_keep = min(n_a, math.floor(r_max * (n_a + n_r) + _FLOOR_EPS))
    order = np.argsort(-a[candidates], kind="stable")  # longest first, ties by index
    argmax_keep = np.sort(candidates[order[:n_keep]])
    return FilterResult(argmax_keep=argmax_keep, repulsion_keep=repulsion_keep, cutoff=cutoff)


def percentile_filter(
    lengths: np.ndarray,
    percentile: float,
    cap: float | None = None,
) -> FilterResult:
    """Const-iteration filter: keep argmax trajectories with length >= min(percentile value, cap).

    With ``percentile=50`` this is the "top half by length" of the paper; because the test is
    ``>=`` the median, ties keep more than half (docs/deviations.md, section 4, item 8), unless
    they were split first (:func:`split_ties`).

    :param lengths: (N,) argmax trajectory lengths (must be non-empty).
    :param percentile: in [0, 100].
    :param cap: optional upper bound ``g`` on the cutoff.
    """
    a = _as_lengths(lengths)  # (N,)
    if a.size == 0:
        raise ValueError("percentile_filter needs at least one trajectory")
    cutoff = float(np.percentile(a, percentile))
    if cap is not None:
        cutoff = min(cutoff, float(cap))
    return FilterResult(
        argmax_keep=np.flatnonzero(a >= cutoff).astype(np.int64),
        repulsion_keep=np.zeros(0, dtype=np.int64),
        cutoff=cutoff,
    )


def filter_level_sets(
    batch: TrajectoryBatch,
    layout: SetLayout,
    ratio: bool,
    horizon: int,
    argmax_percentile: float,
    warm_percentile: float,
    ties: LengthTies = "keep",
    rng: np.random.Generator | None = None,
) -> tuple[TrajectoryBatch, dict[str, float]]:
    """Per start variant keep the long trajectories of a level >= 2 iteration; the from-reset cutoff caps the others.

    Variant 0 (from reset) keeps by ``argmax_percentile``, the warm-up variants by ``warm_percentile``
    capped by variant 0's cutoff. ``ratio``: the argmax/repulsion ratio rule (annealed iterations)
    instead of the plain percentile. ``ties="split"`` breaks length ties at random first
    (:func:`split_ties`, drawing from ``rng``); ``"keep"``, the reference, keeps every tie at the
    cutoff and draws nothing. Returns the kept rows and what was kept (for the logs).
    """
    if ties not in LENGTH_TIES:
        raise ValueError(f"ties must be one of {LENGTH_TIES}, got {ties!r}")
    raw_lengths = batch.lengths.numpy()
    if ties == "split":
        if rng is None:
            raise ValueError('ties="split" needs an rng to break the ties with')
        lengths = split_ties(raw_lengths, rng)
    else:
        lengths = raw_lengths
    source = batch.source.numpy()
    keep: list[np.ndarray] = []
    cap: float | None = None
    n_argmax = n_rep_kept = 0
    for k in range(layout.n_variants):
        a_idx, r_idx = layout.argmax_rows(source, k), layout.repulsion_rows(source, k)
        pct = argmax_percentile if k == 0 else warm_percentile
        if ratio:
            res = ratio_rule(lengths[a_idx], lengths[r_idx], pct, horizon, cap=cap)
        else:
            res = percentile_filter(lengths[a_idx], pct, cap=cap)
        if k == 0:
            cap = res.cutoff
        keep += [a_idx[res.argmax_keep], r_idx[res.repulsion_keep]]
        n_argmax += len(res.argmax_keep)
        n_rep_kept += len(res.repulsion_keep)
    index = np.concatenate(keep)
    argmax_rows = layout.is_argmax(source)
    kept = {
        "argmax": float(n_argmax),
        "repulsion": float(n_rep_kept),
        "cutoff": float(cap if cap is not None else 0.0),
        "argmax_median_length": float(np.median(raw_lengths[argmax_rows])),
        "kept_mean_length": float(raw_lengths[index].mean()) if len(index) else 0.0,
    }
    return batch.select(index), kept

"""Skill grid and skill selection ("find good region"), docs/algorithm.md, section 3.1.

Every compression iteration HLSL scores each point of a fixed latent grid by how informative
(KL of its posterior) and, at levels 2/3, how long its greedy trajectory is, and then resamples
the grid in proportion to those scores.  The resampled list ``S`` is the set of skills the
iteration collects data for.

Everything here is a pure function of its inputs (plus an explicit ``numpy`` generator), so the
rules can be unit-tested without models or environments.

Deviations from the reference implementation (docs/deviations.md), each fixed by default:

* bug h: the reference exponentiates ``KL`` in float32, which overflows for ``KL > ~88``, and
  divides by the weight sum, which is ``0/0`` when every length term is zero.  Here weights are
  kept in float64 log space and normalised with a log-sum-exp; an all-zero length term falls
  back to the KL-only weights (see :func:`selection_log_weights`).
* bug d: the reference truncates an oversized resampled list to its first ``n_total`` entries,
  which systematically drops the *last* grid points.  Here a uniformly random surplus is dropped
  (``drop_trailing=True`` replicates the reference).
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

__all__ = [
    "latent_grid",
    "length_floor",
    "logsumexp",
    "residual_resample",
    "selection_log_weights",
]


def latent_grid(
    points_per_dim: int,
    latent_dim: int,
    low: float = 0.01,
    high: float = 0.99,
) -> np.ndarray:
    """Return the fixed grid of latent skill codes.

    The grid uses ``points_per_dim`` equally spaced *percentiles* in ``[low, high]`` mapped
    through the standard normal inverse CDF, so that the points are equally likely under the
    N(0, I) prior rather than equally spaced in latent space (with the defaults the values run
    from -2.326 to 2.326).  The Cartesian product is ordered row-major: with the defaults, row
    ``20 * a + b`` is ``(v[a], v[b])``, i.e. the first coordinate changes slowest.  This order
    matters because later rules (resampling, bootstrap split) keep "grid order".

    :returns: float32 array of shape ``(points_per_dim ** latent_dim, latent_dim)``.
    """
    if points_per_dim < 1:
        raise ValueError(f"points_per_dim must be >= 1, got {points_per_dim}")
    if latent_dim < 1:
        raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
    if not 0.0 < low <= high < 1.0:
        raise ValueError(f"need 0 < low <= high < 1, got low={low}, high={high}")
    normal = NormalDist()
    percentiles = np.linspace(low, high, points_per_dim)  # (points_per_dim,)
    values = np.array([normal.inv_cdf(float(q)) for q in percentiles], dtype=np.float64)
    # meshgrid with "ij" indexing + C-order reshape gives the row-major Cartesian product.
    axes = np.meshgrid(*([values] * latent_dim), indexing="ij")  # latent_dim x (n, ..., n)
    grid = np.stack(axes, axis=-1).reshape(-1, latent_dim)  # (n ** latent_dim, latent_dim)
    return grid.astype(np.float32)


def length_floor(lengths: np.ndarray, cap: float) -> float:
    """Length offset ``lb = min(median(lengths), cap)`` of the level-2/3 selection weight.

    The paper uses a fixed offset (50 at level 2, 350 at level 3); the reference implementation
    uses the median of the scored lengths, capped by that value, so that early on (when almost
    every trajectory is short) skills that are longer than *typical* still get a positive weight.

    :param lengths: (N,) trajectory lengths of the scored grid skills.
    :param cap: 50 at level 2, 350 at level 3.
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.size == 0:
        raise ValueError("length_floor needs at least one length")
    return float(min(float(np.median(lengths)), float(cap)))


def logsumexp(x: np.ndarray) -> float:
    """Numerically stable ``log(sum(exp(x)))`` of a 1-D array; ``-inf`` if all entries are -inf."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return float("-inf")
    m = float(np.max(x))
    if not np.isfinite(m):
        # all -inf -> -inf; a +inf (or nan) entry dominates -> return it unchanged.
        return m
    return m + float(np.log(np.sum(np.exp(x - m))))


def selection_log_weights(
    kl: np.ndarray,
    lengths: np.ndarray | None = None,
    length_cap: float | None = None,
) -> np.ndarray:
    """Log of the unnormalised selection weights of the grid skills.

    ``w_i = exp(KL_i)`` at the primitive level and
    ``w_i = exp(KL_i) * max(T_i - lb, 0) ** 2`` at levels 2/3 (``lb`` from
    :func:`length_floor`).  A high KL means the encoder can tell this skill's trajectory apart
    from the prior, i.e. the skill is distinctive; the length term favours skills that keep the
    pole up for longer than typical.

    The weights are returned as float64 logs (``KL_i + 2 * log(max(T_i - lb, 0))``, ``-inf``
    where the length term is zero), so ``KL = 1000`` does not overflow (bug h).

    Fallback: if *every* length term is zero (e.g. all trajectories have the same length, so
    none exceeds the median), the reference computes ``0/0``.  Here the length term is then
    dropped and the KL-only weights are returned, i.e. selection degrades to the primitive-level
    rule instead of producing NaNs.

    :param kl: (N,) KL divergence of each grid skill's posterior to the prior.
    :param lengths: (N,) trajectory lengths, or ``None`` for the KL-only (level-1) weight.
    :param length_cap: cap of the length offset (50 at level 2, 350 at level 3); ``None`` uses the
        uncapped median.
    :returns: (N,) float64 log weights.
    """
    kl = np.asarray(kl, dtype=np.float64).reshape(-1)  # (N,)
    if lengths is None:
        return kl.copy()
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)  # (N,)
    if lengths.shape != kl.shape:
        raise ValueError(f"kl and lengths must have the same shape, got {kl.shape} and {lengths.shape}")
    if lengths.size == 0:
        return kl.copy()
    lb = length_floor(lengths, np.inf if length_cap is None else length_cap)
    excess = np.maximum(lengths - lb, 0.0)  # (N,)
    if not np.any(excess > 0.0):
        return kl.copy()  # all-zero length term: fall back to KL only (see docstring)
    with np.errstate(divide="ignore"):
        log_excess = np.log(excess)  # -inf where excess == 0
    return kl + 2.0 * log_excess


def residual_resample(
    log_weights: np.ndarray,
    n_total: int,
    rng: np.random.Generator,
    drop_trailing: bool = False,
) -> np.ndarray:
    """Residual-style resampling of the grid in proportion to ``exp(log_weights)``.

    The weights are scaled to sum to ``n_total`` (stably, via log-sum-exp); grid point ``i``
    then gets ``floor(w_i)`` copies plus one more with probability ``frac(w_i)`` (one
    independent uniform per grid point).  This keeps the expected number of copies exactly
    ``w_i`` with less variance than multinomial sampling.  The result is in grid order.

    The expected size is ``n_total`` but it can exceed it.  Then the surplus is dropped
    uniformly at random, keeping grid order (so no region of the grid is systematically
    penalised; bug d).  ``drop_trailing=True`` replicates the reference, which keeps the first
    ``n_total`` entries and so drops trailing grid points.

    :param log_weights: (N,) float log weights (``-inf`` = weight 0); at least one must be finite.
    :param n_total: target size (400 in the paper).
    :param rng: source of randomness.
    :param drop_trailing: replicate the reference's truncation.
    :returns: (M,) int64 grid indices, non-decreasing, ``M <= n_total``.
    """
    log_weights = np.asarray(log_weights, dtype=np.float64).reshape(-1)  # (N,)
    if n_total < 0:
        raise ValueError(f"n_total must be >= 0, got {n_total}")
    if np.any(np.isnan(log_weights)) or np.any(log_weights == np.inf):
        raise ValueError("log_weights must not contain nan or +inf")
    total = logsumexp(log_weights)
    if not np.isfinite(total):
        raise ValueError("all selection weights are zero")
    scaled = np.exp(log_weights - total) * n_total  # (N,), sums to n_total
    whole = np.floor(scaled)
    frac = scaled - whole
    extra = rng.random(scaled.shape[0]) < frac  # (N,) independent uniforms
    counts = whole.astype(np.int64) + extra.astype(np.int64)  # (N,)
    indices = np.repeat(np.arange(scaled.shape[0], dtype=np.int64), counts)  # (M',), grid order
    if indices.shape[0] > n_total:
        if drop_trailing:
            indices = indices[:n_total]
        else:
            keep = np.sort(rng.choice(indices.shape[0], size=n_total, replace=False))
            indices = indices[keep]
    return indices

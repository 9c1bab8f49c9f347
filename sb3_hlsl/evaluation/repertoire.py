"""Skill-repertoire metrics: is a level's skill set worth acting with? (issue 12, "Metrics")

:mod:`sb3_hlsl.training.diagnostics` says whether a level's grid skills survive and how far they
move the cart, one rollout per skill from reset. That cannot tell a rich repertoire from a thin one:
a level whose 16 skills are 2 behaviours with start-state noise on top, or whose second latent
dimension is dead, scores just as well. The measures here (defined in issue 12, with the
measurements of the seed-0 model they reproduce) ask what a downstream agent needs:

* **N_eff**: how many skills can be told apart by their behaviour, each run from many start states
  (:func:`n_eff`), with its chance level;
* **dimension usage**: does each latent dimension carry information for the encoder
  (:func:`dimension_usage`: posterior-mean variance, mean sigma) and change what the decoder does
  (decoder sensitivity)?
* **survival** from random reset states and from *warm* states, where another skill of the same level
  left the cart (what chaining skills through ``SkillWrapper`` asks of them);
* **composability**: how long an episode lasts when uniformly random skills of the level are chained,
  each from where the last one left the cart, as ``SkillWrapper``'s random policy does
  (:func:`chained_episode_lengths`);
* **consistency**: does a skill's outcome depend more on z than on where it started
  (:func:`consistency`)?
* **steadiness**: is there a skill that holds still (:func:`hold_still_share`) or cruises at a set
  speed (:func:`cruise_share`)?
* **travel spread** across skills.

The estimators are pure NumPy functions of trajectory arrays, so they are tested against hand-made
trajectories with known answers. :func:`repertoire_metrics` runs a model and feeds them; it rolls
every skill out in ONE batch env (two rollouts: from reset, then from warm states), so the full set
for one level costs seconds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.envs.descriptor import EnvDescriptor, EnvFactory, env_descriptor
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import grid_posteriors
from sb3_hlsl.wrappers import DEFAULT_LATENT_SCALE

__all__ = [
    "BEHAVIOUR_FEATURES",
    "MI_BIAS_CORRECTION",
    "RepertoireMetrics",
    "behaviour_features",
    "chained_episode_lengths",
    "consistency",
    "cruise_share",
    "dimension_usage",
    "held_out_predictions",
    "hold_still_share",
    "mutual_information",
    "n_eff",
    "repertoire_metrics",
]

#: names of the columns of :func:`behaviour_features`, in order
BEHAVIOUR_FEATURES: tuple[str, ...] = (
    "travel",
    "mean_velocity",
    "late_velocity",
    "velocity_sd",
    "mean_angle",
    "mean_abs_angle",
    "max_abs_angle",
    "survived_fraction",
)

#: CartPole-mod's episode: the primitive steps a chain of skills is measured over (composability)
CHAIN_STEPS = 1000

#: steps skipped before the cruise share counts (the level-3 sub-skill period, 7 * 7: time to get up to speed)
CRUISE_SKIP = 49


# ---------------------------------------------------------------------------------------------- helpers
def _steps(lengths: np.ndarray | Sequence[int], n_traj: int, t_max: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lengths (N,) int64, valid (N, T) bool)``: the valid-step mask of padded trajectories."""
    lengths = np.asarray(lengths).astype(np.int64).reshape(-1)
    if lengths.shape != (n_traj,):
        raise ValueError(f"lengths must have shape ({n_traj},) (one per trajectory), got {lengths.shape}")
    if lengths.size and (lengths.min() < 0 or lengths.max() > t_max):
        raise ValueError(f"lengths must lie in 0..{t_max} (the step axis), got {lengths.min()}..{lengths.max()}")
    valid = np.arange(t_max)[None, :] < lengths[:, None]  # (N, T)
    return lengths, valid


def _as_steps(name: str, values: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """A (N, T) float64 array of per-step values."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"{name} must have shape (n_traj, T), got {arr.shape}")
    return arr


def _denominator(lengths: np.ndarray, horizon: int | None, skip: int = 0) -> np.ndarray:
    """Steps a share is taken over: the valid steps after ``skip``, or the horizon's (falls count as misses)."""
    if horizon is None:
        return np.maximum(lengths - skip, 0).astype(np.float64)
    if lengths.size and horizon < lengths.max():
        raise ValueError(f"horizon {horizon} is shorter than the longest trajectory ({lengths.max()} steps)")
    return np.full(lengths.shape, max(horizon - skip, 0), dtype=np.float64)


def _share(hits: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """``hits.sum(1) / denominator``, 0 where the denominator is 0."""
    counts = hits.sum(axis=1).astype(np.float64)  # (N,)
    return np.divide(counts, denominator, out=np.zeros_like(counts), where=denominator > 0)


# ---------------------------------------------------------------------------------------------- steadiness
def hold_still_share(
    x_dot: np.ndarray,
    theta: np.ndarray,
    lengths: np.ndarray,
    x_dot_band: float = 0.3,
    theta_band: float = 0.2,
    horizon: int | None = None,
) -> np.ndarray:
    """Per trajectory, the share of its steps in the "hold still" band: ``|x_dot| < 0.3`` and ``|theta| < 0.2``.

    The band of issue 12: a skill that balances in place (a downstream agent's "stop" action) keeps
    the cart slow and the pole near upright. Both inequalities are strict.

    :param x_dot: (n_traj, T) cart velocity per step (m/s); steps at or after ``lengths`` are padding.
    :param theta: (n_traj, T) pole angle per step (rad).
    :param lengths: (n_traj,) valid steps per trajectory; padding is never counted.
    :param x_dot_band: speed below which the cart counts as still.
    :param theta_band: pole angle below which the pole counts as upright.
    :param horizon: None: the share of the trajectory's own valid steps (a trajectory parked in the band
        gives exactly 1.0, whatever its length). An int: the share of ``horizon`` steps, so the steps a
        skill never ran because it fell count as outside the band; a skill cannot score by falling
        early. :func:`repertoire_metrics` passes the level's horizon.
    :returns: (n_traj,) float64 shares in [0, 1]; 0 for a trajectory without steps.
    """
    x_dot, theta = _as_steps("x_dot", x_dot), _as_steps("theta", theta)
    if theta.shape != x_dot.shape:
        raise ValueError(f"x_dot and theta must have the same shape, got {x_dot.shape} and {theta.shape}")
    lengths, valid = _steps(lengths, *x_dot.shape)
    still = valid & (np.abs(x_dot) < x_dot_band) & (np.abs(theta) < theta_band)  # (N, T)
    return _share(still, _denominator(lengths, horizon))


def cruise_share(
    x_dot: np.ndarray,
    lengths: np.ndarray,
    target: float,
    band: float = 0.25,
    skip: int = CRUISE_SKIP,
    horizon: int | None = None,
) -> np.ndarray:
    """Per trajectory, the share of its steps after the first ``skip`` with ``|x_dot - target| <= band``.

    A "cruise" skill holds a speed, which a downstream agent needs to get somewhere at a set pace.
    The first ``skip`` steps (49, one level-3 sub-skill period) are left out: from rest the cart
    needs time to reach the speed.

    :param x_dot: (n_traj, T) cart velocity per step (m/s).
    :param lengths: (n_traj,) valid steps; padding is never counted.
    :param target: the speed (m/s), signed: +1 is to the right.
    :param band: tolerance around ``target`` (inclusive).
    :param skip: steps at the start that do not count.
    :param horizon: None: the share of the valid steps after ``skip`` (0 if there is none). An int:
        the share of the ``horizon - skip`` steps, so a fall counts against the skill (see
        :func:`hold_still_share`).
    :returns: (n_traj,) float64 shares in [0, 1].
    """
    if skip < 0:
        raise ValueError(f"skip must be >= 0, got {skip}")
    x_dot = _as_steps("x_dot", x_dot)
    lengths, valid = _steps(lengths, *x_dot.shape)
    counted = valid & (np.arange(x_dot.shape[1])[None, :] >= skip)  # (N, T)
    hits = counted & (np.abs(x_dot - float(target)) <= band)
    return _share(hits, _denominator(lengths, horizon, skip))


# ---------------------------------------------------------------------------------------------- consistency
def consistency(travel: np.ndarray, labels: np.ndarray) -> tuple[float, float, float]:
    """``(ratio, within_sd, between_sd)``: how much a skill's outcome depends on its start state.

    ``within_sd`` is the mean over skills of the standard deviation of the outcome (the cart's travel)
    across that skill's start states; ``between_sd`` is the standard deviation of the per-skill mean
    outcomes; ``ratio = within_sd / between_sd`` (inf when ``between_sd`` is 0: no skill differs from
    another). Population SDs (ddof 0), as the notes' measurements. Lower is better: issue 12's goal
    is ``ratio <= 1/3`` at level 3 (the seed-0 model has 13 m / 16 m = 0.8). A skill is only useful
    as an action if what it does is set by z rather than by where it started.

    :param travel: (n,) outcome per rollout (e.g. ``x_end - x_0``).
    :param labels: (n,) skill of each rollout (any hashable integer labels).
    """
    travel = np.asarray(travel, dtype=np.float64).reshape(-1)
    labels = np.asarray(labels).reshape(-1)
    if travel.shape != labels.shape or travel.size == 0:
        raise ValueError(f"travel and labels must be non-empty and of the same length, got {travel.shape}, "
                         f"{labels.shape}")
    _, index = np.unique(labels, return_inverse=True)
    counts = np.bincount(index).astype(np.float64)  # (K,)
    means = np.bincount(index, weights=travel) / counts  # (K,)
    within = np.sqrt(np.bincount(index, weights=(travel - means[index]) ** 2) / counts)  # (K,)
    within_sd, between_sd = float(within.mean()), float(means.std())
    ratio = within_sd / between_sd if between_sd > 0 else math.inf
    return float(ratio), within_sd, between_sd


# ---------------------------------------------------------------------------------------------- features
def chained_episode_lengths(segment_lengths: np.ndarray, segment_fell: np.ndarray, limit: int) -> np.ndarray:
    """Episode lengths (primitive steps, at most ``limit``) of chains of skills: (n_chains,).

    Row ``i`` of the inputs is one episode: skill ``k`` ran ``segment_lengths[i, k]`` steps and fell
    if ``segment_fell[i, k]``. The episode is the segments up to the first fall, cut at ``limit`` (the
    env's time limit): a fall after the limit does not count. Segments after a fall are ignored.

    :param segment_lengths: (n_chains, n_segments) int steps of each chained skill.
    :param segment_fell: (n_chains, n_segments) bool, the skill ended by falling.
    :param limit: the episode's step limit (1000 for CartPole-mod).
    """
    lengths = np.asarray(segment_lengths, dtype=np.int64)
    fell = np.asarray(segment_fell, dtype=bool)
    if lengths.ndim != 2 or lengths.shape != fell.shape:
        raise ValueError(f"segment_lengths and segment_fell must be (n_chains, n_segments), got "
                         f"{lengths.shape} and {fell.shape}")
    if limit < 1:
        raise ValueError(f"limit must be >= 1, got {limit}")
    # a segment counts while no EARLIER segment fell (the falling segment itself counts)
    fell_before = np.cumsum(fell, axis=1) - fell > 0
    return np.minimum(np.where(fell_before, 0, lengths).sum(axis=1), limit)


def behaviour_features(
    x: np.ndarray,
    x_dot: np.ndarray,
    theta: np.ndarray,
    lengths: np.ndarray,
    horizon: int | None = None,
) -> np.ndarray:
    """Per-trajectory behaviour features that :func:`n_eff` classifies skills on (columns: ``BEHAVIOUR_FEATURES``).

    They describe what a downstream agent would notice about a skill, none of which the networks
    see directly (x is hidden from them):

    0. ``travel``: ``x`` at the last valid step minus ``x`` at the first (m);
    1. ``mean_velocity``: mean ``x_dot`` over the valid steps (m/s);
    2. ``late_velocity``: mean ``x_dot`` over the second half of the valid steps (the speed the skill
       settles at, not its start-up);
    3. ``velocity_sd``: SD of ``x_dot`` (a wobbling drift vs a steady speed);
    4. ``mean_angle``: mean ``theta`` (leaning into a direction);
    5. ``mean_abs_angle``: mean ``|theta|`` (how upright);
    6. ``max_abs_angle``: largest ``|theta|`` (how close to falling);
    7. ``survived_fraction``: ``length / horizon`` (when it falls, if it does).

    :param x: (n_traj, T) cart position per step.
    :param x_dot: (n_traj, T) cart velocity.
    :param theta: (n_traj, T) pole angle.
    :param lengths: (n_traj,) valid steps, each >= 1.
    :param horizon: the length of a trajectory that never fails (default T).
    :returns: (n_traj, 8) float64.
    """
    x, x_dot, theta = _as_steps("x", x), _as_steps("x_dot", x_dot), _as_steps("theta", theta)
    if not x.shape == x_dot.shape == theta.shape:
        raise ValueError(f"x, x_dot and theta must have the same shape, got {x.shape}, {x_dot.shape}, {theta.shape}")
    n, t_max = x.shape
    lengths, valid = _steps(lengths, n, t_max)
    if n and lengths.min() < 1:
        raise ValueError("every trajectory needs at least one valid step for its behaviour features")
    horizon = t_max if horizon is None else int(horizon)
    rows = np.arange(n)
    steps = np.arange(t_max)[None, :]
    late = valid & (steps >= (lengths // 2)[:, None])  # (N, T): second half, never empty

    def mean(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return np.where(mask, values, 0.0).sum(axis=1) / mask.sum(axis=1)

    mean_v = mean(x_dot, valid)
    abs_theta = np.abs(theta)
    columns = [
        x[rows, lengths - 1] - x[:, 0],
        mean_v,
        mean(x_dot, late),
        np.sqrt(mean((x_dot - mean_v[:, None]) ** 2, valid)),
        mean(theta, valid),
        mean(abs_theta, valid),
        np.where(valid, abs_theta, 0.0).max(axis=1),
        lengths / float(horizon),
    ]
    return np.stack(columns, axis=1)


def _generic_features(observations: np.ndarray, lengths: np.ndarray, horizon: int) -> np.ndarray:
    """Features for an env that declares no position / velocity / angle: per dim mean and change, plus length.

    ``observations`` (N, T, D) -> (N, 2 D + 1): the mean of each observation dimension over the valid
    steps, its last-minus-first change, and ``length / horizon``. Nothing env-specific is assumed.
    """
    n, t_max, _ = observations.shape
    lengths, valid = _steps(lengths, n, t_max)
    if n and lengths.min() < 1:
        raise ValueError("every trajectory needs at least one valid step for its behaviour features")
    rows = np.arange(n)
    means = np.where(valid[:, :, None], observations, 0.0).sum(axis=1) / lengths[:, None]  # (N, D)
    change = observations[rows, lengths - 1] - observations[:, 0]  # (N, D)
    return np.concatenate([means, change, (lengths / float(horizon))[:, None]], axis=1)


# ---------------------------------------------------------------------------------------------- N_eff
def _lda_predict(
    x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, n_classes: int, shrinkage: float
) -> np.ndarray:
    """Shrinkage LDA: standardise on the training rows, pooled covariance shrunk to its mean diagonal.

    Predicts the class whose mean is nearest in the Mahalanobis metric of the pooled within-class
    covariance (equal priors; ties -> the lowest class). Shrinkage keeps the covariance invertible
    when features are collinear (travel and mean velocity nearly are) or constant within classes.
    """
    centre = x_train.mean(axis=0)
    scale = x_train.std(axis=0)
    scale = np.where(scale > 1e-9, scale, 1.0)  # a constant feature carries nothing; avoid 0/0
    z_train = (x_train - centre) / scale  # (n_train, p)
    z_test = (x_test - centre) / scale  # (n_test, p)
    p = z_train.shape[1]
    counts = np.bincount(y_train, minlength=n_classes).astype(np.float64)  # (K,)
    sums = np.zeros((n_classes, p))
    np.add.at(sums, y_train, z_train)
    means = sums / np.maximum(counts, 1.0)[:, None]  # (K, p)
    resid = z_train - means[y_train]
    cov = resid.T @ resid / max(len(z_train) - n_classes, 1)  # (p, p) pooled within-class covariance
    level = float(np.trace(cov)) / p
    level = level if level > 0 else 1.0  # zero spread within every class: Euclidean distances
    cov = (1.0 - shrinkage) * cov + (shrinkage * level + 1e-9) * np.eye(p)
    precision_means = np.linalg.solve(cov, means.T)  # (p, K)
    # ||z - m_k||^2 in the metric, less the part that is the same for every k
    score = -2.0 * z_test @ precision_means + np.sum(means.T * precision_means, axis=0)[None, :]  # (n_test, K)
    score[:, counts == 0] = np.inf  # a class absent from the training rows cannot be predicted
    return np.argmin(score, axis=1)


def held_out_predictions(
    features: np.ndarray,
    labels: np.ndarray,
    n_folds: int = 5,
    seed: int = 0,
    shrinkage: float = 0.1,
) -> np.ndarray:
    """Each sample's skill as predicted by a classifier that did not see it (cross-validated over start states).

    Each skill's samples (its rollouts from different start states) are dealt at random into
    ``n_folds`` folds of near-equal size; a shrinkage LDA (:func:`_lda_predict`) trained on the other
    folds predicts each fold. So a skill is recognised only if its behaviour repeats across start
    states, not because one start state was memorised. ``n_folds`` is capped at the smallest skill's
    sample count.

    :param features: (n, p) behaviour features.
    :param labels: (n,) integer skill labels (any values).
    :param n_folds: folds per skill (>= 2).
    :param seed: the fold assignment's seed (the prediction is deterministic given it).
    :param shrinkage: weight of the covariance's mean diagonal in the pooled covariance, in [0, 1].
    :returns: (n,) predicted labels (values from ``labels``).
    """
    features = np.asarray(features, dtype=np.float64)
    labels = np.asarray(labels).reshape(-1)
    if features.ndim != 2 or features.shape[0] != labels.shape[0]:
        raise ValueError(f"features must be (n, p) with n = len(labels), got {features.shape} and {labels.shape}")
    if not np.all(np.isfinite(features)):
        raise ValueError("features must be finite")
    if not 0.0 <= shrinkage <= 1.0:
        raise ValueError(f"shrinkage must lie in [0, 1], got {shrinkage}")
    classes, y = np.unique(labels, return_inverse=True)
    counts = np.bincount(y)
    if len(classes) < 2:
        return labels.copy()
    folds_used = min(int(n_folds), int(counts.min()))
    if folds_used < 2:
        raise ValueError(f"every skill needs >= 2 samples (start states) for a held-out prediction; "
                         f"the smallest has {counts.min()}")
    rng = np.random.default_rng(seed)
    fold = np.empty(len(y), dtype=np.int64)
    for k in range(len(classes)):
        members = rng.permutation(np.flatnonzero(y == k))
        fold[members] = np.arange(len(members)) % folds_used
    predicted = np.empty(len(y), dtype=np.int64)
    for f in range(folds_used):
        test = fold == f
        predicted[test] = _lda_predict(features[~test], y[~test], features[test], len(classes), shrinkage)
    return classes[predicted]


#: multiple of the Miller-Madow term that :func:`mutual_information` subtracts (see there for the calibration)
MI_BIAS_CORRECTION = 1.5


def mutual_information(confusion: np.ndarray, bias_correction: float = MI_BIAS_CORRECTION) -> float:
    """Mutual information (nats) between true and predicted skill, from a confusion matrix (rows: true).

    Plug-in estimate ``sum p(y, k) log(p(y, k) / (p(y) p(k)))``, less ``bias_correction`` times the
    Miller-Madow bias of the conditional entropy H(pred | true), ``sum_y (R_y - 1) / (2 n)`` with
    ``R_y`` the number of distinct predictions for true skill y; clipped to ``[0, log K]``.

    Why a correction, and why 1.5: a finite sample biases the plug-in MI upward. m skills that
    behave alike, predicted at random among themselves, give ``~(m - 1)^2 / (2 n)`` nats by chance
    (the chi-square bias), and cross-validation adds ~20-30% more (a held-out sample's own class
    mean was fitted without it, so held-out samples avoid their own class: measured on 16 x 40
    synthetic skills, 1.16x for 16 alike skills and 1.28x for 4 groups of 4). One Miller-Madow term
    removes about that much on average, which leaves a dead latent axis (4 groups of 4) at 4.0 +-
    0.03, half the time above 4; 1.5 terms keep it at 3.91 (max 3.96 over 12 data sets) and a
    perfect classifier is not corrected at all (every ``R_y`` is 1). With partial confusions the
    1.5x estimate on 40 starts per skill is within 3% of the plug-in value on 400 starts (e.g. 12.9
    vs 12.9, 6.0 vs 6.3, 3.7 vs 3.75 of 16), slightly on the low side, which is the side to err on.

    :param confusion: (K, K') counts ``confusion[true, predicted]``.
    :param bias_correction: multiple of the Miller-Madow term subtracted (0: the plug-in estimate,
        1: Miller-Madow).
    """
    counts = np.asarray(confusion, dtype=np.float64)
    if counts.ndim != 2 or np.any(counts < 0):
        raise ValueError(f"confusion must be a 2-D array of counts, got shape {counts.shape}")
    n = counts.sum()
    if n <= 0:
        raise ValueError("confusion has no samples")
    counts = counts[counts.sum(axis=1) > 0]  # skills without samples carry nothing
    joint = counts / n
    p_true = joint.sum(axis=1, keepdims=True)  # (K, 1)
    p_pred = joint.sum(axis=0, keepdims=True)  # (1, K')
    nz = joint > 0
    mi = float(np.sum(joint[nz] * np.log(joint[nz] / (p_true * p_pred)[nz])))
    mi -= float(bias_correction) * float(np.sum(np.count_nonzero(counts, axis=1) - 1)) / (2.0 * n)
    return float(np.clip(mi, 0.0, math.log(counts.shape[0])))


def _held_out_mi(features: np.ndarray, y: np.ndarray, n_classes: int, n_folds: int, seeds: Sequence[int]) -> float:
    """Mean over fold assignments of the corrected held-out MI (nats); ``y`` in 0..K-1."""
    values = []
    for s in seeds:
        predicted = held_out_predictions(features, y, n_folds, s)
        confusion = np.zeros((n_classes, n_classes))
        np.add.at(confusion, (y, predicted), 1.0)
        values.append(mutual_information(confusion))
    return float(np.mean(values))


def n_eff(
    features: np.ndarray,
    labels: np.ndarray,
    n_folds: int = 5,
    seed: int = 0,
    n_repeats: int = 8,
    n_permutations: int = 4,
) -> tuple[float, float]:
    """``(n_eff, chance)``: the number of skills that can be told apart by their behaviour, and its chance level.

    ``n_eff = exp(I(true skill; predicted skill))``: a held-out classifier (:func:`held_out_predictions`:
    shrinkage LDA on standardised features, each skill's start states split into ``n_folds`` folds)
    guesses each rollout's skill, and the mutual information of its confusion matrix
    (:func:`mutual_information`, bias-corrected, nats) is exponentiated. K skills that are perfectly
    told apart give K; K skills that are 4 behaviours (one dead latent axis on a 4 x 4 grid) give
    <= 4; skills the classifier cannot tell apart give ~1. Unlike a classification accuracy it
    credits partial distinctions (confusing neighbours only still carries information). The MI is
    averaged over ``n_repeats`` fold assignments (seeds ``seed ..``), which reduces the noise that
    the assignment adds.

    ``chance`` is the same estimator with the labels randomly permuted (mean over ``n_permutations``
    permutations): what skills without any behavioural difference would score on this many samples.
    The bias correction keeps it near 1; ``n_eff`` well above ``chance`` is real structure.

    :param features: (n, p) behaviour features (e.g. :func:`behaviour_features`).
    :param labels: (n,) skill labels, >= 2 samples per skill.
    :param n_folds: folds per skill (capped at the smallest skill's sample count).
    :param seed: seeds the fold assignments and the permutations.
    :param n_repeats: fold assignments averaged over.
    :param n_permutations: permutations for the chance level.
    :returns: floats in ``[1, K]``.
    """
    features = np.asarray(features, dtype=np.float64)
    labels = np.asarray(labels).reshape(-1)
    classes, y = np.unique(labels, return_inverse=True)
    if len(classes) < 2:
        return 1.0, 1.0
    seeds = [seed + r for r in range(max(int(n_repeats), 1))]
    value = math.exp(_held_out_mi(features, y, len(classes), n_folds, seeds))
    rng = np.random.default_rng([seed, 1])
    chance = [
        math.exp(_held_out_mi(features, rng.permutation(y), len(classes), n_folds, seeds))
        for _ in range(max(int(n_permutations), 1))
    ]
    return float(value), float(np.mean(chance))


# ---------------------------------------------------------------------------------------------- latent usage
def dimension_usage(mu: np.ndarray | Tensor, logvar: np.ndarray | Tensor) -> dict[str, np.ndarray]:
    """Per latent dimension: ``mu_var`` (variance of the posterior mean over the rollouts) and ``sigma_mean``.

    A dimension the encoder uses maps different skills to different posterior means (``mu_var``
    around the prior's 1) with a small sigma; a collapsed one has ``mu_var ~ 0`` and ``sigma ~ 1``
    (the prior: the KL pushed it there because it carries nothing). Issue 12's goal is
    ``mu_var >= 0.25`` on every dimension.

    :param mu: (n, latent) posterior means of rollouts (e.g. of :func:`grid_posteriors`).
    :param logvar: (n, latent) posterior log-variances.
    :returns: ``{"mu_var": (latent,), "sigma_mean": (latent,)}`` float64 arrays (population variance).
    """
    mu_np = np.asarray(mu.detach().cpu().numpy() if isinstance(mu, Tensor) else mu, dtype=np.float64)
    lv_np = np.asarray(logvar.detach().cpu().numpy() if isinstance(logvar, Tensor) else logvar, dtype=np.float64)
    if mu_np.ndim != 2 or mu_np.shape != lv_np.shape or mu_np.shape[0] == 0:
        raise ValueError(f"mu and logvar must be non-empty (n, latent) arrays, got {mu_np.shape} and {lv_np.shape}")
    return {"mu_var": mu_np.var(axis=0), "sigma_mean": np.exp(0.5 * lv_np).mean(axis=0)}


# ---------------------------------------------------------------------------------------------- the model probe
@dataclass(frozen=True)
class RepertoireMetrics:
    """The repertoire of one level, measured by :func:`repertoire_metrics`.

    :param level: the level measured.
    :param horizon: its horizon (steps of a skill that never fails).
    :param n_skills_probed: probe skills (the ``n_points ** latent_dim`` percentile grid, 16 by default).
    :param n_starts: random reset states each probe skill was run from.
    :param n_eff: distinguishable probe skills (:func:`n_eff`), in [1, n_skills_probed].
    :param n_eff_chance: its chance level (labels permuted).
    :param mu_var: per latent dim, the variance of the encoder's posterior mean over the probe rollouts.
    :param sigma_mean: per latent dim, the mean posterior sigma (1 = carries nothing).
    :param decoder_sensitivity: per latent dim, the mean |change of the action probabilities| per unit
        change of z along that dim, on states the probe skills visited (see :func:`repertoire_metrics`).
    :param survival_reset: share of probe rollouts from reset that did not fall within the horizon.
    :param survival_warm: the same from warm states (where a random skill of the level left the cart);
        None when the env cannot set its state or no warm-up survived.
    :param chain_length: mean episode length (primitive steps, at most ``chain_steps``) when uniformly
        random skills of the level are chained from reset, each from where the last left the cart
        (:func:`chained_episode_lengths`); None when the env cannot set its state.
    :param chain_steps: the episode limit of ``chain_length`` (CartPole-mod's 1000 steps).
    :param consistency: within-skill SD of the travel / SD of the skills' mean travel (:func:`consistency`).
    :param travel_within_sd: mean over probe skills of the travel's SD across start states (m).
    :param travel_between_sd: SD of the probe skills' mean travel (m).
    :param travel_spread: SD of the travel over all probe rollouts from reset (m).
    :param hold_still_best: the best still-grid skill's mean hold-still share (falls count against it).
    :param cruise_best: per target speed (m/s), the best still-grid skill's mean cruise share.

    Fields that need a position, velocity or angle the env's descriptor does not declare are None.
    """

    level: int
    horizon: int
    n_skills_probed: int
    n_starts: int
    n_eff: float
    n_eff_chance: float
    mu_var: tuple[float, ...]
    sigma_mean: tuple[float, ...]
    decoder_sensitivity: tuple[float, ...]
    survival_reset: float
    survival_warm: float | None = None
    chain_length: float | None = None
    chain_steps: int | None = None
    consistency: float | None = None
    travel_within_sd: float | None = None
    travel_between_sd: float | None = None
    travel_spread: float | None = None
    hold_still_best: float | None = None
    cruise_best: Mapping[float, float] | None = None

    def to_dict(self) -> dict[str, float]:
        """Flat ``{name: float}`` for TensorBoard / metrics.json: ``mu_var_0``, ``cruise_+1.0``, ...; None left out.

        ``consistency`` may be ``inf`` (no skill's mean travel differs); ``json.dump`` writes it as ``Infinity``.
        """
        out: dict[str, float] = {}
        for name in ("level", "horizon", "n_skills_probed", "n_starts", "n_eff", "n_eff_chance"):
            out[name] = float(getattr(self, name))
        for name in ("mu_var", "sigma_mean", "decoder_sensitivity"):
            for d, value in enumerate(getattr(self, name)):
                out[f"{name}_{d}"] = float(value)
        for name in ("survival_reset", "survival_warm", "chain_length", "chain_steps", "consistency",
                     "travel_within_sd", "travel_between_sd", "travel_spread", "hold_still_best"):
            value = getattr(self, name)
            if value is not None:
                out[name] = float(value)
        for target, share in (self.cruise_best or {}).items():
            out[f"cruise_{float(target):+.1f}"] = float(share)
        return out


def _skill_action_probs(hierarchy: SkillHierarchy, level: int, obs: Tensor, z: Tensor) -> Tensor:
    """The action probabilities (S, A) of level-``level`` skills ``z`` (S, latent) in states ``obs`` (S, obs_dim).

    Every level picks its sub-skill in ``obs`` (as at the start of a skill), down to the primitive
    policy: what the skill does first in that state.
    """
    code = z
    for lv in range(level, 1, -1):
        code = hierarchy.sub_skill(lv, obs, code)
    return torch.softmax(hierarchy.primitive_logits(obs, code), dim=-1)


def _decoder_sensitivity(
    hierarchy: SkillHierarchy, level: int, obs: Tensor, z: Tensor, step: float
) -> tuple[float, ...]:
    """Per latent dim: mean over states and actions of ``|p(z + h e_d) - p(z - h e_d)| / (2 h)``."""
    values = []
    for d in range(hierarchy.latent_dim):
        shift = torch.zeros_like(z)
        shift[:, d] = step
        up = _skill_action_probs(hierarchy, level, obs, z + shift)  # (S, A)
        diff = up - _skill_action_probs(hierarchy, level, obs, z - shift)
        values.append(float(diff.abs().double().mean()) / (2.0 * step))
    return tuple(values)


def _column(observations: np.ndarray, dim: int | None) -> np.ndarray | None:
    return None if dim is None else observations[:, :, dim]


def _box_grid(points: int, latent_dim: int, latent_scale: float) -> np.ndarray:
    """``latent_scale * a`` for ``a`` on a ``points^latent_dim`` grid of the wrapper's Box(-1, 1): (M, latent)."""
    axis = np.linspace(-1.0, 1.0, points)
    axes = np.meshgrid(*([axis] * latent_dim), indexing="ij")
    return latent_scale * np.stack(axes, axis=-1).reshape(-1, latent_dim)


@torch.no_grad()
def repertoire_metrics(
    hierarchy: SkillHierarchy,
    level: int,
    env_id: str | gym.Env | EnvFactory = "CartPole-mod",
    n_points: int = 4,
    n_starts: int = 40,
    still_points: int = 9,
    seed: int = 0,
    latent_scale: float = DEFAULT_LATENT_SCALE,
    *,
    still_starts: int = 8,
    cruise_targets: Sequence[float] = (-1.0, 1.0),
    cruise_skip: int | None = None,
    descriptor: EnvDescriptor | None = None,
    sensitivity_states: int = 2048,
    sensitivity_step: float = 0.1,
    chains: int = 64,
    chain_steps: int = CHAIN_STEPS,
) -> RepertoireMetrics:
    """Measure the repertoire of ``level``'s skills (:class:`RepertoireMetrics`), all rollouts in one batch env.

    Three skill sets run together from random reset states (argmax actions, the level's full horizon):

    * **probe**: the ``n_points ** latent_dim`` percentile grid (:func:`latent_grid`, 4 x 4), each from
      ``n_starts`` reset states. Gives ``survival_reset``, ``n_eff`` (on :func:`behaviour_features`, or
      generic per-dimension features where the env declares no position / velocity / angle),
      consistency and travel, the encoder's posteriors (:func:`grid_posteriors`: ``mu_var``,
      ``sigma_mean``) and the decoder sensitivity (finite difference of the skill's action probabilities
      in ``z``, see :func:`_skill_action_probs`, on up to ``sensitivity_states`` visited states,
      each with the skill that visited it).
    * **warm-up**: as many uniformly random skills of the level, ``z = latent_scale * U(-1, 1)^latent``
      (what ``SkillWrapper``'s uniform random policy picks). Where they did not fall, their final
      states are warm start states; the probe skills then run again from those (a second rollout on
      the same env, only the probe copies active) for ``survival_warm``.
    * **still grid**: ``z = latent_scale * a`` for ``a`` on a ``still_points^latent_dim`` grid of the
      wrapper's action box, each from ``still_starts`` reset states: the best skill's mean
      :func:`hold_still_share` and, per target speed, its mean :func:`cruise_share`, both over the
      full horizon so that a fall counts against a skill.

    Then ``chains`` episodes of chained skills run on a second batch env of that size: a new uniformly
    random skill every full horizon, each from where the last one ended, until the pole falls or
    ``chain_steps`` steps passed (``chain_length``).

    The env is built with ``make_batch_env(env_id, n, seed, time_limit=False)``: a skill's survival is
    about falling, and a 4-level horizon exceeds CartPole-mod's 1000-step limit.

    :param hierarchy: the model.
    :param level: the level measured (1 .. ``hierarchy.n_levels``).
    :param env_id: the env (an id, a Gymnasium env or a factory).
    :param n_points: probe grid points per latent dimension.
    :param n_starts: reset states per probe skill (>= 2: N_eff is cross-validated over them).
    :param still_points: still-grid points per dimension of the wrapper's box.
    :param seed: seeds the reset states, the warm-up skills and the N_eff folds.
    :param latent_scale: the wrapper's ``z = latent_scale * action`` (its default by default).
    :param still_starts: reset states per still-grid skill.
    :param cruise_targets: speeds (m/s) of the cruise shares.
    :param cruise_skip: steps the cruise share skips; None: 49 (``CRUISE_SKIP``) where the horizon is
        longer, else half the horizon (a 7-step primitive skill).
    :param descriptor: where position, velocity and angle live; None: the env's own.
    :param sensitivity_states: at most this many visited states for the decoder sensitivity.
    :param sensitivity_step: the finite difference's half step in z.
    :param chains: episodes of chained random skills for ``chain_length`` (0: not measured).
    :param chain_steps: their step limit (CartPole-mod's episode, 1000).
    """
    hierarchy.config.check_level(level)
    if n_starts < 2:
        raise ValueError(f"n_starts must be >= 2 (N_eff is cross-validated across start states), got {n_starts}")
    if n_points < 1 or still_points < 1 or still_starts < 1:
        raise ValueError("n_points, still_points and still_starts must be >= 1")
    horizon = hierarchy.horizon(level)
    latent = hierarchy.latent_dim
    rng = np.random.default_rng(seed)

    probe = latent_grid(n_points, latent).astype(np.float64)  # (K, latent)
    n_skills = probe.shape[0]
    labels = np.repeat(np.arange(n_skills), n_starts)  # (P,): row r is skill r // n_starts
    n_probe = n_skills * n_starts
    warm_codes = latent_scale * rng.uniform(-1.0, 1.0, size=(n_probe, latent))  # (P, latent)
    still = _box_grid(still_points, latent, latent_scale)  # (M, latent)
    n_still = still.shape[0] * still_starts
    codes = np.concatenate([np.repeat(probe, n_starts, axis=0), warm_codes, np.repeat(still, still_starts, axis=0)])
    skills = torch.from_numpy(codes.astype(np.float32))  # (P + P + M * still_starts, latent)
    probe_rows = np.arange(n_probe)
    warm_rows = n_probe + probe_rows
    still_rows = 2 * n_probe + np.arange(n_still)

    env = make_batch_env(env_id, skills.shape[0], seed, time_limit=False)
    try:
        facts = env_descriptor(env) if descriptor is None else descriptor
        batch, _ = rollout(hierarchy, level, skills, env)
        survival_warm = _warm_survival(hierarchy, level, skills, env, batch, probe_rows, warm_rows, rng)
    finally:
        env.close()
    chain_length = _chain_length(hierarchy, level, env_id, chains, chain_steps, latent_scale, seed + 1, rng)

    assert batch.terminated is not None
    fell = batch.terminated.numpy()
    lengths = batch.lengths.numpy()
    observations = batch.observations.numpy().astype(np.float64)  # (B, T, obs_dim)
    x, x_dot, theta = (_column(observations, d) for d in (facts.position_dim, facts.velocity_dim, facts.angle_dim))

    # N_eff on the probe rollouts' behaviour
    p_obs, p_len = observations[probe_rows], lengths[probe_rows]
    if x is not None and x_dot is not None and theta is not None:
        features = behaviour_features(x[probe_rows], x_dot[probe_rows], theta[probe_rows], p_len, horizon)
    else:
        features = _generic_features(p_obs, p_len, horizon)
    value, chance = n_eff(features, labels, seed=seed)

    # the encoder's and the decoder's use of each latent dimension
    probe_batch = batch.select(probe_rows)
    mu, logvar = grid_posteriors(hierarchy, level, probe_batch)
    usage = dimension_usage(mu, logvar)
    visited = np.argwhere(probe_batch.valid_mask().numpy())  # (n_visited, 2): (row, step)
    if len(visited) > sensitivity_states:
        visited = visited[np.sort(rng.choice(len(visited), sensitivity_states, replace=False))]
    row, step = torch.from_numpy(visited[:, 0]), torch.from_numpy(visited[:, 1])
    states = probe_batch.observations[row, step]  # (S, obs_dim)
    state_codes = skills[row]  # (S, latent): the probe skill that visited the state (probe rows come first)
    sensitivity = _decoder_sensitivity(hierarchy, level, states, state_codes, sensitivity_step)

    travel_fields: dict[str, float | None] = {}
    if x is not None:
        travel = x[probe_rows, p_len - 1] - x[probe_rows, 0]  # (P,): as behaviour_features' column 0
        ratio, within, between = consistency(travel, labels)
        travel_fields = {"consistency": ratio, "travel_within_sd": within, "travel_between_sd": between,
                         "travel_spread": float(np.std(travel))}

    hold_best: float | None = None
    cruise_best: dict[float, float] | None = None
    s_len = lengths[still_rows]
    per_skill = (still.shape[0], still_starts)
    if x_dot is not None and theta is not None:
        share = hold_still_share(x_dot[still_rows], theta[still_rows], s_len, horizon=horizon)
        hold_best = float(share.reshape(per_skill).mean(axis=1).max())
    if x_dot is not None:
        skip = cruise_skip if cruise_skip is not None else (CRUISE_SKIP if horizon > CRUISE_SKIP else horizon // 2)
        cruise_best = {}
        for target in cruise_targets:
            share = cruise_share(x_dot[still_rows], s_len, float(target), skip=skip, horizon=horizon)
            cruise_best[float(target)] = float(share.reshape(per_skill).mean(axis=1).max())

    return RepertoireMetrics(
        level=int(level),
        horizon=int(horizon),
        n_skills_probed=int(n_skills),
        n_starts=int(n_starts),
        n_eff=value,
        n_eff_chance=chance,
        mu_var=tuple(float(v) for v in usage["mu_var"]),
        sigma_mean=tuple(float(v) for v in usage["sigma_mean"]),
        decoder_sensitivity=sensitivity,
        survival_reset=float(np.mean(~fell[probe_rows])),
        survival_warm=survival_warm,
        chain_length=chain_length,
        chain_steps=int(chain_steps) if chain_length is not None else None,
        hold_still_best=hold_best,
        cruise_best=cruise_best,
        **travel_fields,  # type: ignore[arg-type]
    )


def _warm_survival(
    hierarchy: SkillHierarchy,
    level: int,
    skills: Tensor,
    env: BatchEnv,
    batch: TrajectoryBatch,
    probe_rows: np.ndarray,
    warm_rows: np.ndarray,
    rng: np.random.Generator,
) -> float | None:
    """Share of probe rollouts that survive from where the warm-up skills left the cart (None if unmeasurable).

    Each probe copy starts from the final state of a warm-up that did not fall, dealt at random
    (every survivor used about equally often). Only the probe copies run (``active``).
    """
    if batch.final_states is None or batch.terminated is None:
        return None  # the env cannot report (so not set) its state
    survivors = warm_rows[~batch.terminated.numpy()[warm_rows]]
    if len(survivors) == 0:
        return None
    starts = np.zeros_like(batch.final_states)
    starts[probe_rows] = batch.final_states[survivors[rng.permutation(len(probe_rows)) % len(survivors)]]
    probe_mask = np.zeros(len(starts), dtype=bool)
    probe_mask[probe_rows] = True
    warm, _ = rollout(hierarchy, level, skills, env, start_states=starts, start_mask=probe_mask, active=probe_mask)
    assert warm.terminated is not None
    return float(np.mean(~warm.terminated.numpy()[probe_rows]))


def _chain_length(
    hierarchy: SkillHierarchy,
    level: int,
    env_id: str | gym.Env | EnvFactory,
    chains: int,
    chain_steps: int,
    latent_scale: float,
    env_seed: int,
    rng: np.random.Generator,
) -> float | None:
    """Mean episode length of ``chains`` chains of uniformly random level skills (None if unmeasurable).

    One rollout per link, only the chains still standing active; each link starts where the chain's
    last link ended (``final_states``), as ``SkillWrapper`` hands a new skill the current state.
    """
    if chains < 1:
        return None
    horizon = hierarchy.horizon(level)
    n_links = -(-chain_steps // horizon)  # ceil
    env = make_batch_env(env_id, chains, env_seed, time_limit=False)
    lengths = np.zeros((chains, n_links), dtype=np.int64)
    fell = np.zeros((chains, n_links), dtype=bool)
    try:
        starts: np.ndarray | None = None
        standing = np.ones(chains, dtype=bool)
        for link in range(n_links):
            codes = torch.from_numpy((latent_scale * rng.uniform(-1.0, 1.0, (chains, hierarchy.latent_dim)))
                                     .astype(np.float32))
            batch, _ = rollout(hierarchy, level, codes, env, start_states=starts,
                               start_mask=None if starts is None else standing, active=standing)
            if link == 0 and batch.final_states is None:
                return None  # the env cannot report (so not set) its state
            assert batch.terminated is not None
            lengths[:, link] = np.where(standing, batch.lengths.numpy(), 0)
            fell[:, link] = standing & batch.terminated.numpy()
            standing &= ~fell[:, link]
            if not standing.any():
                break
            starts = batch.final_states
    finally:
        env.close()
    return float(chained_episode_lengths(lengths, fell, chain_steps).mean())

"""Skill-repertoire estimators: statistics of trajectory arrays that say whether a skill set is worth acting with.

Pure NumPy functions of padded trajectory arrays (``(n_traj, T)`` per-step values plus the valid
``lengths``) and of labels and posteriors; no env, no model. The probe
(:func:`~sb3_hlsl.evaluation.repertoire.repertoire_metrics`) rolls a model's skills out and feeds
them. The measures:

* **N_eff** (:func:`n_eff`): how many skills can be told apart by their behaviour
  (:func:`behaviour_features`, or :func:`generic_features` for an env without a declared position,
  velocity and angle), each run from many start states, with its chance level;
* **dimension usage** (:func:`dimension_usage`): does each latent dimension carry information for
  the encoder (posterior-mean variance, mean sigma)?
* **composability** (:func:`chained_episode_lengths`): how long an episode of chained skills lasts;
* **consistency** (:func:`consistency`): does a skill's outcome depend more on z than on where it
  started?
* **steadiness**: the share of steps a skill holds still (:func:`hold_still_share`) or cruises at a
  set speed (:func:`cruise_share`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from torch import Tensor

__all__ = [
    "BEHAVIOUR_FEATURES",
    "CRUISE_SKIP",
    "MI_BIAS_CORRECTION",
    "behaviour_features",
    "chained_episode_lengths",
    "consistency",
    "cruise_share",
    "dimension_usage",
    "generic_features",
    "held_out_predictions",
    "hold_still_share",
    "mutual_information",
    "n_eff",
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

    A skill that balances in place (a downstream agent's "stop" action) keeps the cart slow and the
    pole near upright. Both inequalities are strict.

    :param x_dot: (n_traj, T) cart velocity per step (m/s); steps at or after ``lengths`` are padding.
    :param theta: (n_traj, T) pole angle per step (rad).
    :param lengths: (n_traj,) valid steps per trajectory; padding is never counted.
    :param x_dot_band: speed below which the cart counts as still.
    :param theta_band: pole angle below which the pole counts as upright.
    :param horizon: None: the share of the trajectory's own valid steps (a trajectory parked in the band
        gives exactly 1.0, whatever its length). An int: the share of ``horizon`` steps, so the steps a
        skill never ran because it fell count as outside the band; a skill cannot score by falling
        early. :func:`~sb3_hlsl.evaluation.repertoire.repertoire_metrics` passes the level's horizon.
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
    another). Population SDs (ddof 0). Lower is better: a skill is only useful as an action if what
    it does is set by z rather than by where it started.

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


def locomotion_features(
    x: np.ndarray,
    x_dot: np.ndarray,
    height: np.ndarray,
    lengths: np.ndarray,
    horizon: int | None = None,
    lateral: np.ndarray | None = None,
) -> np.ndarray:
    """Behaviour features of a legged or swimming body (MuJoCo): how it travels and how it carries itself.

    The travel columns of :func:`behaviour_features` (travel, mean and late velocity of the torso's
    x, the SD of that velocity), then the torso's mean height and its SD (upright, crouching,
    hopping) and ``length / horizon`` (when it falls). ``height`` is the descriptor's ``height_dim``.

    ``lateral``: the torso's second planar coordinate (y, for a body that moves on a plane: Ant,
    Swimmer), or None. A skill that walks sideways differs from one that stands only there, so
    its travel columns are appended too, on per-step displacements (the descriptor names no y
    velocity; the features are standardised before they are classified, so the unit does not
    matter).

    :returns: (n_traj, 7) float64, (n_traj, 11) with ``lateral``.
    """
    height = _as_steps("height", height)
    travel = behaviour_features(x, x_dot, np.zeros_like(height), lengths, horizon)
    n, t_max = height.shape
    lengths, valid = _steps(lengths, n, t_max)
    mean_h = np.where(valid, height, 0.0).sum(axis=1) / lengths
    sd_h = np.sqrt(np.where(valid, (height - mean_h[:, None]) ** 2, 0.0).sum(axis=1) / lengths)
    columns = [travel[:, :4], mean_h[:, None], sd_h[:, None], travel[:, 7:8]]
    if lateral is not None:
        y = _as_steps("lateral", lateral)
        if y.shape != height.shape:
            raise ValueError(f"lateral and height must have the same shape, got {y.shape} and {height.shape}")
        # (N, T): y[t + 1] - y[t], the last valid step's taken from the step before it (0 for 1 step)
        step = np.diff(y, axis=1, append=y[:, -1:])
        rows = np.arange(n)
        step[rows, lengths - 1] = np.where(lengths > 1, step[rows, np.maximum(lengths - 2, 0)], 0.0)
        columns.append(behaviour_features(y, step, np.zeros_like(height), lengths, horizon)[:, :4])
    return np.concatenate(columns, axis=1)


def generic_features(observations: np.ndarray, lengths: np.ndarray, horizon: int) -> np.ndarray:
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

    Why a correction: a finite sample biases the plug-in MI upward. m skills that behave alike,
    predicted at random among themselves, give ``~(m - 1)^2 / (2 n)`` nats by chance (the chi-square
    bias), and cross-validation adds more (a held-out sample's own class mean was fitted without it,
    so held-out samples avoid their own class). :data:`MI_BIAS_CORRECTION` is the multiple of the
    Miller-Madow term that keeps m groups of alike skills below m (a dead latent axis of a 4 x 4
    grid below 4) at 40 start states per skill, erring low on partial confusions; a perfect
    classifier is not corrected at all (every ``R_y`` is 1).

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
    (the prior: the KL pushed it there because it carries nothing).

    :param mu: (n, latent) posterior means of rollouts (e.g. of :func:`grid_posteriors`).
    :param logvar: (n, latent) posterior log-variances.
    :returns: ``{"mu_var": (latent,), "sigma_mean": (latent,)}`` float64 arrays (population variance).
    """
    mu_np = np.asarray(mu.detach().cpu().numpy() if isinstance(mu, Tensor) else mu, dtype=np.float64)
    lv_np = np.asarray(logvar.detach().cpu().numpy() if isinstance(logvar, Tensor) else logvar, dtype=np.float64)
    if mu_np.ndim != 2 or mu_np.shape != lv_np.shape or mu_np.shape[0] == 0:
        raise ValueError(f"mu and logvar must be non-empty (n, latent) arrays, got {mu_np.shape} and {lv_np.shape}")
    return {"mu_var": mu_np.var(axis=0), "sigma_mean": np.exp(0.5 * lv_np).mean(axis=0)}

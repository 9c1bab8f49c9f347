"""Primitive repulsion labels and bootstrap position choice (docs/algorithm.md, section 3.2).

Repulsion data teaches the primitive what a skill should NOT do: the rollouts stay greedy, but
the recorded action *labels* at some (state, action) pairs are flipped to a non-argmax action.
Which pairs are flipped depends on the decoder's confidence (max action probability):

* "high" / "mid" / "low" flip the pairs whose confidence rank (ascending) lies in
  ``REPULSION_RANKS`` -- note these ranks only cover the 10 LEAST confident of the 20 pairs,
  inherited from a 10-step version of the reference (docs/deviations.md, section 4, item 5) --
  plus every pair within ``1e-3`` of that band (ties).
* In the bootstrap sampler, the "edge" slots (positions just before a recorded fall) are
  flipped as well, because the actions that led to a fall are the ones to unlearn.

Deviation (docs/deviations.md, bug b), fixed by default: the reference flips every slot
``j < number of edge positions`` without capping at the 10 slots that actually hold edge
positions, so with >= 6 falls in the 600-step buffer it also flips some of the random slots
10..19 and, with >= 10 falls, all 20 labels.  :func:`edge_flip_mask` caps at 10 (``cap=None``
replicates the reference).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "REPULSION_RANKS",
    "bootstrap_positions",
    "confidence_band_mask",
    "edge_flip_mask",
    "flip_actions",
    "flip_continuous_actions",
]

#: (lo, hi) sorted-confidence ranks (ascending, inclusive) of the three repulsion sets.
REPULSION_RANKS: dict[str, tuple[int, int]] = {"high": (7, 9), "mid": (3, 6), "low": (0, 2)}


def confidence_band_mask(
    confidence: np.ndarray,
    lo: int,
    hi: int,
    band: float = 1e-3,
) -> np.ndarray:
    """Mark the pairs whose confidence lies in the rank band ``[lo, hi]`` widened by ``band``.

    Per row: sort the confidences ascending; the band is
    ``[sorted[lo] - band, sorted[hi] + band]`` (inclusive); every pair whose confidence lies in
    it is marked.  The widening makes near-ties flip together (so the number of flipped pairs
    can exceed ``hi - lo + 1``; docs/deviations.md, bug f).

    :param confidence: (B, P) max action probability at each chosen pair.
    :param lo: lower sorted rank, ``0 <= lo <= hi``.
    :param hi: upper sorted rank, ``lo <= hi < P``.
    :param band: tie tolerance (1e-3 in the reference).
    :returns: (B, P) bool mask.
    """
    conf = np.asarray(confidence, dtype=np.float64)
    if conf.ndim != 2:
        raise ValueError(f"confidence must have shape (B, P), got {conf.shape}")
    if not 0 <= lo <= hi < conf.shape[1]:
        raise ValueError(f"need 0 <= lo <= hi < P={conf.shape[1]}, got lo={lo}, hi={hi}")
    ranked = np.sort(conf, axis=1)  # (B, P)
    lower = ranked[:, lo : lo + 1] - band  # (B, 1)
    upper = ranked[:, hi : hi + 1] + band  # (B, 1)
    return (conf >= lower) & (conf <= upper)


def edge_flip_mask(
    n_edge_positions: np.ndarray,
    n_pairs: int,
    cap: int | None = 10,
) -> np.ndarray:
    """Slots flipped because they hold edge (pre-fall) positions in the bootstrap sampler.

    Slot ``j`` is flipped iff ``j < min(n_edge_positions, cap)``.  Slots ``0..9`` hold the edge
    positions (padded with random ones), so ``cap=10`` flips exactly the slots that hold real
    edge positions.  ``cap=None`` replicates the reference (bug b): no cap, so the random slots
    ``10..19`` get flipped too when there are more than 10 edge positions.

    :param n_edge_positions: (B,) number of edge positions per skill (2 per remembered fall).
    :param n_pairs: slots per skill (20).
    :param cap: maximum number of flipped slots, or ``None`` for the reference behaviour.
    :returns: (B, n_pairs) bool mask.
    """
    n = np.asarray(n_edge_positions, dtype=np.int64).reshape(-1)  # (B,)
    limit = n if cap is None else np.minimum(n, cap)  # (B,)
    return np.arange(n_pairs, dtype=np.int64)[None, :] < limit[:, None]


def flip_actions(
    actions: np.ndarray,
    flip: np.ndarray,
    n_actions: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Replace the flipped labels by a uniformly chosen *different* action.

    Adding a uniform offset in ``[1, n_actions)`` modulo ``n_actions`` gives each other action
    with equal probability; for two actions it is simply the other one.  Unflipped entries are
    returned unchanged; the input is not modified.

    :param actions: (B, P) integer action labels in ``[0, n_actions)``.
    :param flip: (B, P) bool mask of entries to flip.
    :param n_actions: size of the discrete action space (>= 2).
    :param rng: source of randomness.
    :returns: (B, P) new labels, same dtype as ``actions``.
    """
    if n_actions < 2:
        raise ValueError(f"flipping needs at least 2 actions, got {n_actions}")
    actions = np.asarray(actions)
    flip = np.asarray(flip, dtype=bool)
    if flip.shape != actions.shape:
        raise ValueError(f"flip shape {flip.shape} != actions shape {actions.shape}")
    if np.any(actions < 0) or np.any(actions >= n_actions):
        raise ValueError(f"actions must lie in [0, {n_actions})")
    out = actions.copy()
    offsets = rng.integers(1, n_actions, size=int(flip.sum()))  # (n_flipped,)
    out[flip] = ((actions[flip] + offsets) % n_actions).astype(actions.dtype)
    return out


def flip_continuous_actions(actions: np.ndarray, flip: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The box analogue of :func:`flip_actions`: a flipped label moves to the opposite half of the box.

    Per action dimension, ``u' = -s * v`` with ``s`` the sign of the label (a random sign where it is
    exactly 0) and ``v ~ U(0, 1)``: a uniform draw from the half of [-1, 1] that the label is not in.
    With two discrete actions ("push left" / "push right" as the two halves of a 1-D box) this is
    "the other action"; it stays a *different* action for every label, including labels near the
    centre, which a plain mirror ``-u`` would leave where they were (docs/deviations.md, section 6).

    :param actions: (B, P, A) normalised labels in [-1, 1].
    :param flip: (B, P) bool mask of the pairs to flip (every dimension of a flipped pair moves).
    :param rng: source of randomness.
    :returns: (B, P, A) new labels, float32; the input is not modified.
    """
    actions = np.asarray(actions, dtype=np.float32)
    flip = np.asarray(flip, dtype=bool)
    if actions.ndim != 3 or flip.shape != actions.shape[:2]:
        raise ValueError(f"need actions (B, P, A) and flip (B, P), got {actions.shape} and {flip.shape}")
    out = actions.copy()
    chosen = actions[flip]  # (n_flipped, A)
    sign = np.sign(chosen)
    zero = sign == 0
    sign[zero] = rng.choice([-1.0, 1.0], size=int(zero.sum()))
    out[flip] = (-sign * rng.uniform(0.0, 1.0, size=chosen.shape)).astype(np.float32)
    return out


def bootstrap_positions(
    end_positions: Sequence[np.ndarray],
    buffer_len: int,
    n_edge_slots: int = 10,
    n_random_slots: int = 10,
    *,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Choose the buffer positions that are relabelled for each skill in the bootstrap sampler.

    For each skill the buffer of ``buffer_len`` steps collected with the old model contains
    some falls, ending at positions ``E``.  Slots ``0..n_edge_slots-1`` are the flattened list
    ``[max(E-7, 0), max(E-1, 0)]`` over the remembered ends (7 = a level-2 chunk before the
    fall, 1 = the last step before it), padded with uniform random positions in
    ``[0, buffer_len)`` and cut to ``n_edge_slots``; slots after that are
    ``n_random_slots`` uniform random positions.

    Random draws per skill, in order: ``n_edge_slots`` padding positions (always drawn, even if
    unused, so the random stream does not depend on the number of falls), then
    ``n_random_slots`` random positions.

    :param end_positions: per skill, a 1-D int array of run end positions ``E < buffer_len``.
    :param buffer_len: buffer size (600).
    :param n_edge_slots: number of edge slots (10).
    :param n_random_slots: number of random slots (10).
    :param rng: source of randomness (keyword-only).
    :returns: ``(positions, n_edge_positions)``. positions: (B, n_edge_slots + n_random_slots)
        int64 buffer positions. n_edge_positions: (B,) int64, ``2 * len(E)`` -- NOT capped; the
        cap is applied by :func:`edge_flip_mask`.
    """
    n_slots = n_edge_slots + n_random_slots
    positions = np.zeros((len(end_positions), n_slots), dtype=np.int64)  # (B, n_slots)
    n_edge = np.zeros(len(end_positions), dtype=np.int64)  # (B,)
    for b, ends in enumerate(end_positions):
        e = np.asarray(ends, dtype=np.int64).reshape(-1)  # (n_ends,)
        if np.any(e < 0) or np.any(e >= buffer_len):
            raise ValueError(f"end positions must lie in [0, {buffer_len})")
        edges = np.stack([np.maximum(e - 7, 0), np.maximum(e - 1, 0)], axis=1).reshape(-1)  # (2 n_ends,)
        padding = rng.integers(0, buffer_len, size=n_edge_slots)  # (n_edge_slots,)
        positions[b, :n_edge_slots] = np.concatenate([edges, padding])[:n_edge_slots]
        positions[b, n_edge_slots:] = rng.integers(0, buffer_len, size=n_random_slots)
        n_edge[b] = edges.size
    return positions, n_edge

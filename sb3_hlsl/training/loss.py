"""ELBO loss of the HLSL VAEs (docs/algorithm.md, section 3.4).

Per batch (sums, not means):

* reconstruction: for every position with recorded action probability ``p``, a *normal* weight
  contributes ``-log(p + 1e-6)`` and a *tail* weight ``-log(1 - p + 1e-6)`` (unlikelihood: it
  pushes the recorded action's probability down, because the last actions of a trajectory that
  ended early are the ones that made the pole fall);
* KL: ``beta * sum_b KL_b``; total = reconstruction + beta * KL.

Deviation (docs/deviations.md, bug a), fixed by default: the reference does not mask the padding
after a trajectory's end, so up to 69/70 (level 2) or 489/490 (level 3) padded positions per short
trajectory enter with normal weight and target action 0 at the zero state ("push left at the
rest state").  :func:`loss_position_weights` gives them weight 0 unless ``mask_padding=False``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = [
    "LossShaping",
    "LossTerms",
    "default_tail_length",
    "elbo_loss",
    "kl_free_bits",
    "kl_standard_normal",
    "loss_position_weights",
]

#: Added inside both logs so that p -> 0 (normal) or p -> 1 (tail) stays finite (reference value).
LOG_EPS = 1e-6


def default_tail_length(level: int) -> int:
    """Number of final positions of an early-ended trajectory that get the tail (unlikelihood) weight.

    Level 1 has no lengths, hence no tail (0); level 2: 7 (one primitive chunk); level 3: 25.
    The reference has only three levels; for level >= 4 this project keeps the level-3 value 25
    (a choice, not from the reference; docs/deviations.md, section 3.8): the tail is meant to
    cover the few primitive steps that led to the fall, which does not grow with the number of
    levels above them.
    """
    if level < 1:
        raise ValueError(f"level must be >= 1, got {level}")
    if level == 1:
        return 0
    if level == 2:
        return 7
    return 25


def loss_position_weights(
    lengths: Tensor | None,
    horizon: int,
    tail_length: int,
    mask_padding: bool,
    *,
    device: torch.device | str | None = None,
) -> tuple[Tensor, Tensor]:
    """Per-position normal and tail weights of the reconstruction term.

    * ``lengths is None`` (primitive level): every position is normal, there is no tail; the
      weights have shape ``(1, horizon)`` and broadcast against any batch.
    * Otherwise, for a trajectory of length ``L``: valid positions ``t < L`` are normal, except
      that if the trajectory ended early (``L < horizon``) its last ``tail_length`` valid
      positions ``[max(L - tail_length, 0), L)`` are tail instead.  Padded positions
      ``t >= L`` get weight 0 if ``mask_padding`` (default), else normal weight 1 (bug a).
      A trajectory with ``L == horizon`` did not fall, so it has no tail.

    :param lengths: (B,) integer lengths in ``[0, horizon]``, or ``None``.
    :param horizon: full trajectory length T (20 / 70 / 490).
    :param tail_length: see :func:`default_tail_length`.
    :param mask_padding: mask padded positions out of the loss (fix of bug a).
    :param device: device of the result when ``lengths`` is None (else ``lengths.device``).
    :returns: ``(normal, tail)``. normal: (B, T) float32 weights (``(1, T)`` when ``lengths`` is
        None). tail: (B, T) float32 weights, disjoint from ``normal`` (each position has weight 1
        in at most one of them).
    """
    if horizon <= 0:
        raise ValueError(f"horizon must be positive, got {horizon}")
    if tail_length < 0:
        raise ValueError(f"tail_length must be >= 0, got {tail_length}")
    if lengths is None:
        normal = torch.ones((1, horizon), dtype=torch.float32, device=device)
        return normal, torch.zeros_like(normal)
    lengths = torch.as_tensor(lengths).reshape(-1).long()  # (B,)
    if bool((lengths < 0).any()) or bool((lengths > horizon).any()):
        raise ValueError(f"lengths must lie in [0, {horizon}]")
    t = torch.arange(horizon, device=lengths.device)[None, :]  # (1, T)
    length = lengths[:, None]  # (B, 1)
    valid = t < length  # (B, T)
    ended_early = length < horizon  # (B, 1)
    tail_start = torch.clamp(length - tail_length, min=0)  # (B, 1)
    tail = valid & ended_early & (t >= tail_start)  # (B, T)
    normal = valid & ~tail
    if not mask_padding:
        normal = normal | ~valid  # reference: padding enters with normal weight
    return normal.float(), tail.float()


@dataclass(frozen=True)
class LossShaping:
    """How a level's ELBO weighs its KL term; extensions set it (the defaults are the paper's ELBO).

    :param free_bits: per-dimension KL floor in nats (:func:`kl_free_bits`); 0: none.
    :param beta_target: the KL weight the logistic annealing rises to and the constant phases use.
    """

    free_bits: float = 0.0
    beta_target: float = 1.0


class LossTerms(NamedTuple):
    """Scalar loss terms of one batch (float64; ``total`` carries the gradient).

    :param total: ``reconstruction + beta * kl``.
    :param reconstruction: ``nll + unlikelihood``.
    :param kl: sum of the per-sample KL (without beta).
    :param nll: normal part, ``sum normal_w * -log(p + 1e-6)``.
    :param unlikelihood: tail part, ``sum tail_w * -log(1 - p + 1e-6)``.
    """

    total: Tensor
    reconstruction: Tensor
    kl: Tensor
    nll: Tensor
    unlikelihood: Tensor


def elbo_loss(
    log_prob: Tensor,
    normal_w: Tensor,
    tail_w: Tensor,
    kl: Tensor,
    beta: float,
    tail_prob: Tensor | None = None,
) -> LossTerms:
    """Negative ELBO of a batch as sums over samples and positions.

    Computed in float64 (as the reference does) so that ``1 - p`` for confident decoders keeps
    its precision.

    :param log_prob: (B, T) log pi(recorded action) of the decoder.
    :param normal_w: (B, T) or (1, T) normal weights (see :func:`loss_position_weights`).
    :param tail_w: (B, T) or (1, T) tail weights.
    :param kl: (B,) per-sample KL to the prior (see :func:`kl_standard_normal`).
    :param beta: KL weight.
    :param tail_prob: (B, T) what the tail term reads as "the probability of the recorded action";
        None: ``exp(log_prob)`` (discrete actions). A Gaussian's density can exceed 1, so continuous
        actions pass its peak-relative kernel instead (docs/deviations.md, section 6).
    """
    lp = log_prob.to(torch.float64)  # (B, T)
    p = torch.exp(lp) if tail_prob is None else tail_prob.to(torch.float64)  # (B, T)
    nw = normal_w.to(device=lp.device, dtype=torch.float64)
    tw = tail_w.to(device=lp.device, dtype=torch.float64)
    nll = (nw * -torch.log(p + LOG_EPS)).sum() if tail_prob is None else (nw * -lp).sum()
    unlikelihood = (tw * -torch.log(1.0 - p + LOG_EPS)).sum()
    reconstruction = nll + unlikelihood
    kl_sum = kl.to(torch.float64).sum()
    total = reconstruction + float(beta) * kl_sum
    return LossTerms(
        total=total, reconstruction=reconstruction, kl=kl_sum, nll=nll, unlikelihood=unlikelihood
    )


def kl_standard_normal(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, diag(exp(logvar))) || N(0, I)) per sample.

    ``-0.5 * sum_d (1 + logvar - mu^2 - exp(logvar))`` over the last dimension.

    :param mu: (B, D) posterior means.
    :param logvar: (B, D) posterior log-variances.
    :returns: (B,) KL (no free bits: the reference's KL tolerance is 0).
    """
    return -0.5 * torch.sum(1.0 + logvar - mu.pow(2) - torch.exp(logvar), dim=-1)


def kl_free_bits(mu: Tensor, logvar: Tensor, free_bits: float) -> Tensor:
    """Per-sample KL with every latent dimension's term floored at ``free_bits`` nats: (B,).

    ``sum_d max(KL_d, free_bits)``: below the floor a dimension's KL has no gradient, so the loss
    does not squeeze its posterior onto the prior. ``free_bits == 0`` is :func:`kl_standard_normal`
    itself (the same float operations, so the reference path is bit for bit unchanged).
    """
    if free_bits == 0.0:
        return kl_standard_normal(mu, logvar)
    per_dim = -0.5 * (1.0 + logvar - mu.pow(2) - torch.exp(logvar))  # (B, D)
    return torch.clamp(per_dim, min=free_bits).sum(dim=-1)

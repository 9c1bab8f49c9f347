"""One training call of a level's VAE on a data set (docs/algorithm.md, section 3.4): epochs of minibatch ELBO steps."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.training.beta import BetaMode, BetaSchedule, n_batches
from sb3_hlsl.training.loss import LossShaping, default_tail_length, elbo_loss, kl_free_bits, loss_position_weights
from sb3_hlsl.training.settings import TrainSettings

StepHook = Callable[[dict[str, float]], None]
#: An extra term of a gradient step's loss (an extension's, :meth:`Extension.auxiliary_loss`): given
#: the number of positions of the step's minibatch (rows x horizon), a scalar float64 tensor whose
#: gradient is added to the ELBO's. It is a sum over positions, as the ELBO is.
AuxiliaryLoss = Callable[[int], Tensor]


class NonFiniteLossError(RuntimeError):
    """The loss or a gradient became NaN/inf; training stopped before the parameters were corrupted."""


@dataclass
class TrainStats:
    """Per-sample means over a training call (the reference logs loss / NLL / KL per sample)."""

    gradient_steps: int = 0
    samples: int = 0
    loss: float = 0.0
    reconstruction: float = 0.0
    kl: float = 0.0
    beta: float = 0.0
    grad_norm: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def freeze_all_but(hierarchy: SkillHierarchy, level: int) -> None:
    """Only the trained level's parameters get gradients (lower levels still pass them through)."""
    for p in hierarchy.parameters():
        p.requires_grad_(False)
    for p in hierarchy.level_parameters(level):
        p.requires_grad_(True)


def make_optimizer(hierarchy: SkillHierarchy, level: int, learning_rate: float) -> torch.optim.Optimizer:
    """Adam on the level's parameters (the reference's AdamW with weight decay 0).

    The fused implementation (one kernel for all parameters, on CPU and CUDA) where this torch
    has it: a step is tiny, so the per-parameter ops of the other implementations cost more than
    the arithmetic. Its update is Adam's; only the float rounding differs from ``foreach``.
    """
    params = list(hierarchy.level_parameters(level))
    try:
        return torch.optim.Adam(params, lr=learning_rate, fused=True)
    except (RuntimeError, TypeError, ValueError):  # a device or dtype without the fused kernel
        return torch.optim.Adam(params, lr=learning_rate, foreach=True)


class AdamStep:
    """``optimizer.step()`` of a fused :class:`torch.optim.Adam`, with its per-step Python work done once.

    torch's step re-gathers the parameter and state lists, groups them by device and dtype, and
    adds 1 to every parameter's step counter in a loop of tiny ops: ~0.3 ms a step for the ~40
    small tensors of a level, about 5% of a training run. Here the lists are gathered once per
    training call, the step counters are 0-d views of one buffer (one add for all), and the same
    fused kernel gets the same arguments, so the update is the same bits. The state stays in the
    optimizer (``state_dict`` is unchanged). Anything unusual (no fused kernel, several groups or
    devices, amsgrad, a parameter without a gradient) takes torch's own ``step``.
    """

    def __init__(self, optimizer: torch.optim.Optimizer) -> None:
        self.optimizer = optimizer
        self._ready = False
        group = optimizer.param_groups[0]
        self._fast = (
            isinstance(optimizer, torch.optim.Adam)
            and len(optimizer.param_groups) == 1
            and bool(group.get("fused"))
            and not group["amsgrad"]
            and not group["maximize"]
            and not group.get("capturable", False)
            and not group.get("differentiable", False)
            and not group.get("decoupled_weight_decay", False)
            and not isinstance(group["lr"], Tensor)
            and len({(p.device, p.dtype) for p in group["params"]}) == 1
        )

    def _gather(self) -> None:
        """The state lists, once the state exists; the step counters become views of one buffer."""
        group = self.optimizer.param_groups[0]
        self.params: list[Tensor] = list(group["params"])
        states = [self.optimizer.state[p] for p in self.params]
        self.exp_avgs = [s["exp_avg"] for s in states]
        self.exp_avg_sqs = [s["exp_avg_sq"] for s in states]
        self.steps = torch.stack([s["step"] for s in states])  # (n_params,): all equal in practice
        for i, state in enumerate(states):
            state["step"] = self.steps[i]
        self.step_views = [s["step"] for s in states]
        self._ready = True

    def step(self) -> None:
        group = self.optimizer.param_groups[0]
        grads = [p.grad for p in group["params"]]
        if not self._fast or any(g is None for g in grads):
            self.optimizer.step()  # torch skips parameters without a gradient (their counters stay behind)
            return
        if not self._ready:
            if any(not self.optimizer.state[p] for p in group["params"]):
                self.optimizer.step()  # torch creates the state at a parameter's first step
                return
            self._gather()
        self.steps.add_(1)
        torch._fused_adam_(
            self.params, grads, self.exp_avgs, self.exp_avg_sqs, [], self.step_views,
            amsgrad=False, lr=group["lr"], beta1=group["betas"][0], beta2=group["betas"][1],
            weight_decay=group["weight_decay"], eps=group["eps"], maximize=False, grad_scale=None, found_inf=None,
        )


class TrainingRows(NamedTuple):
    """The rows of a minibatch that the ELBO reads (a ``TrajectoryBatch`` serves as well).

    A training step gathers only these, not the probabilities, labels and states a full
    :meth:`TrajectoryBatch.select` copies: at 60,000 steps a run, every copy counts.
    """

    observations: Tensor  # (B, T, obs_dim)
    actions: Tensor  # (B, T)
    lengths: Tensor  # (B,)

    @property
    def horizon(self) -> int:
        return int(self.observations.shape[1])


def elbo_terms(
    hierarchy: SkillHierarchy,
    level: int,
    batch: TrajectoryBatch | TrainingRows,
    eps: Tensor,
    mask_padding: bool,
    beta: float = 1.0,
    lower_features: Tensor | None = None,
    position_weights: tuple[Tensor, Tensor] | None = None,
    free_bits: float = 0.0,
):
    """Encode, reparameterise with ``eps`` (B, latent), decode teacher-forced: the ELBO terms of ``batch``.

    ``lower_features``: the batch's frozen lower-level encoder summaries, if computed already
    (:meth:`SkillHierarchy.lower_encoder_features`). ``position_weights``: its rows of
    :func:`loss_position_weights`, if computed already (they depend on the lengths only).
    ``free_bits``: the per-dimension KL floor at levels >= 2 (:func:`kl_free_bits`; 0: none).
    """
    if level == 1:
        mu, logvar = hierarchy.encode(1, batch.observations, actions=batch.actions)
        lengths = None
        horizon = batch.horizon
    else:
        mu, logvar = hierarchy.encode(level, batch.observations, lengths=batch.lengths, lower_features=lower_features)
        lengths = batch.lengths
        horizon = hierarchy.horizon(level)
    z = mu + torch.exp(0.5 * logvar) * eps
    tail_prob = None
    if hierarchy.continuous:
        log_prob, tail_prob = hierarchy.gaussian_log_probs(level, batch.observations, batch.actions, z)  # (B, T)
    else:
        log_prob = hierarchy.log_probs(level, batch.observations, batch.actions, z)  # (B, T) float64
    if position_weights is None:
        position_weights = loss_position_weights(lengths, horizon, default_tail_length(level), mask_padding)
    normal_w, tail_w = position_weights
    kl = kl_free_bits(mu, logvar, free_bits if level >= 2 else 0.0)
    return elbo_loss(log_prob, normal_w, tail_w, kl, beta, tail_prob)


def clip_gradients_(grads: list[Tensor], clip_value: float, clip_norm: float) -> Tensor:
    """Clamp every gradient element to [-clip_value, clip_value], then scale all to global norm <= clip_norm.

    The arithmetic of ``clip_grad_value_`` followed by ``clip_grad_norm_`` (foreach, the same ops
    in the same order, so the same bits), without their per-call grouping of the tensors by device
    and dtype: at ~60,000 steps a run that Python work was ~5% of training. ``grads`` must share
    one device and dtype (one level's parameters do). Returns the norm before scaling (a tensor:
    no read-back here).
    """
    if not grads:
        return torch.zeros(())
    torch._foreach_clamp_min_(grads, -clip_value)
    torch._foreach_clamp_max_(grads, clip_value)
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
    torch._foreach_mul_(grads, torch.clamp(clip_norm / (total + 1e-6), max=1.0))
    return total


def train_vae(
    hierarchy: SkillHierarchy,
    level: int,
    data: TrajectoryBatch,
    epochs: int,
    beta_mode: BetaMode,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    settings: TrainSettings,
    shaping: LossShaping,
    on_step: StepHook | None = None,
    auxiliary: Sequence[AuxiliaryLoss] = (),
) -> TrainStats:
    """Train level ``level`` on ``data`` for ``epochs`` epochs (reshuffled each epoch).

    ``settings`` gives the minibatch size, the gradient clipping and the padding mask; ``shaping``
    the KL floor and weight. Beta follows ``beta_mode`` ("logistic" restarts at every call and rises
    to ``shaping.beta_target``; "const" is ``shaping.beta_target``, 1 in the reference). Each step
    clips gradients element-wise to [-grad_clip_value, grad_clip_value], then to global norm
    ``grad_clip_norm``. ``auxiliary``: extra loss terms added to every step's ELBO (the logged loss
    is their total; reconstruction and KL stay the ELBO's).
    Raises :class:`NonFiniteLossError` BEFORE the optimiser step if the loss or a gradient is not
    finite, so the parameters stay the last good ones.
    """
    batch_size, mask_padding = settings.batch_size, settings.fix_mask_padding
    clip_value, clip_norm = settings.grad_clip_value, settings.grad_clip_norm
    free_bits = shaping.free_bits if level >= 2 else 0.0
    n = len(data)
    if n == 0:
        raise ValueError(f"level-{level} training got an empty data set (every trajectory was filtered out)")
    freeze_all_but(hierarchy, level)
    hierarchy.train()
    # What does not change during the call is computed once: the frozen lower encoder stages'
    # summaries of every trajectory, and every row's loss position weights.
    features = None if level < 3 else hierarchy.lower_encoder_features(level, data.observations, data.lengths)
    horizon = data.horizon if level == 1 else hierarchy.horizon(level)
    normal_all, tail_all = loss_position_weights(
        None if level == 1 else data.lengths, horizon, default_tail_length(level), mask_padding
    )
    per_epoch = n_batches(n, batch_size)
    schedule = BetaSchedule.for_training(n, epochs, mode=beta_mode, batch_size=batch_size, target=shaping.beta_target)
    params = [p for group in optimizer.param_groups for p in group["params"]]
    adam = AdamStep(optimizer)
    stats = TrainStats()
    step = 0
    for _epoch in range(epochs):
        order = torch.randperm(n, generator=generator)
        for k in range(per_epoch):
            idx = order[k * batch_size : (k + 1) * batch_size]
            batch = TrainingRows(data.observations[idx], data.actions[idx], data.lengths[idx])
            beta = schedule(step)
            eps = torch.randn(len(idx), hierarchy.latent_dim, generator=generator)
            lower = None if features is None else features[idx]
            weights = (normal_all, tail_all) if level == 1 else (normal_all[idx], tail_all[idx])
            terms = elbo_terms(hierarchy, level, batch, eps, mask_padding, beta, lower, weights, free_bits)
            total = terms.total
            for extra in auxiliary:
                total = total + extra(len(idx) * batch.horizon)
            for p in params:  # zero_grad(set_to_none=True) without its per-call profiling wrapper
                p.grad = None
            total.backward()
            norm = clip_gradients_([p.grad for p in params if p.grad is not None], clip_value, clip_norm)
            # One read-back per step for everything the checks and the logs need.
            loss_value, reconstruction, kl, grad_norm = torch.stack(
                (total.detach(), terms.reconstruction.detach(), terms.kl.detach(), norm.double())
            ).tolist()
            if not all(math.isfinite(v) for v in (loss_value, grad_norm)):
                raise NonFiniteLossError(
                    f"level-{level} loss became {loss_value} (gradient norm {grad_norm}) at step {step}; "
                    "the parameters were not updated"
                )
            adam.step()
            step += 1
            b = len(idx)
            stats.gradient_steps += 1
            stats.samples += b
            stats.loss += loss_value
            stats.reconstruction += reconstruction
            stats.kl += kl
            stats.beta = beta
            stats.grad_norm = grad_norm
            if on_step is not None:
                on_step({
                    "loss": loss_value / b,
                    "reconstruction": reconstruction / b,
                    "kl": kl / b,
                    "elbo": -(reconstruction + kl) / b,
                    "beta": beta,
                    "grad_norm": grad_norm,
                })
    if stats.samples:
        for name in ("loss", "reconstruction", "kl"):
            setattr(stats, name, getattr(stats, name) / stats.samples)
    hierarchy.eval()
    return stats

"""Behaviour diversity in the skill selection of levels >= 2 (not in the paper)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from sb3_hlsl.extensions.base import Extension, ExtensionError, is_int_at_least, register_extension

if TYPE_CHECKING:
    from sb3_hlsl.envs.descriptor import EnvDescriptor
    from sb3_hlsl.sampling.data import TrajectoryBatch
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer


def behaviour_novelty(features: np.ndarray, leave_one_out: bool = True) -> np.ndarray:
    """How rare each skill's behaviour is among the scored skills: ``-log`` of a kernel density.

    A Gaussian kernel density in standardised feature space with Scott's bandwidth
    ``N ** (-1 / (F + 4))``. A feature with no spread carries no information and is ignored; with
    none left every novelty is 0.

    Leave-one-out (a skill is not its own neighbour) has no bound: a skill d bandwidths from its
    nearest neighbour gets about ``d**2 / 2``, so one outlier can take a selection's whole weight
    (on Hopper-v5, level 2's effective share falls from 0.85 to 0.01 at weight 0.3). With the skill
    in its own density (``leave_one_out=False``) the density is at least the skill's own kernel,
    so the novelty is at most ``log N``: an isolated skill weighs as much as a cluster of skills
    that behave alike, and ``weight=1`` is a selection uniform over behaviours.

    :param features: (N, F) behaviour features of the N skills (e.g. travel and final speed).
    :param leave_one_out: leave each skill out of its own density (unbounded) or keep it (bounded).
    :returns: (N,) float64 novelty, larger for rarer behaviour; shifted so its minimum is 0.
    """
    x = np.asarray(features, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"features must be (N, F), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("behaviour features must be finite")
    n = x.shape[0]
    x = x[:, x.std(axis=0) > 0]
    if n < 2 or x.shape[1] == 0:
        return np.zeros(n)
    z = (x - x.mean(axis=0)) / x.std(axis=0)  # (N, F')
    bandwidth = n ** (-1.0 / (z.shape[1] + 4))
    sq = ((z[:, None, :] - z[None, :, :]) ** 2).sum(axis=-1) / bandwidth**2  # (N, N)
    if leave_one_out:
        np.fill_diagonal(sq, np.inf)  # a skill is not its own neighbour
    nearest = sq.min(axis=1, keepdims=True)  # (N, 1), for a stable log-sum-exp
    log_density = -0.5 * nearest[:, 0] + np.log(np.exp(-0.5 * (sq - nearest)).sum(axis=1))
    novelty = -log_density
    return novelty - novelty.min()


def common_window(batch: TrajectoryBatch, candidates: np.ndarray) -> int:
    """The shortest rollout among ``candidates`` (the skills with weight): the span every candidate has.

    Describing every candidate over the same span keeps a skill that falls (and so moves by falling)
    from looking rare, or far-travelled, for falling.
    """
    return int(batch.lengths[torch.from_numpy(candidates)].min())


def behaviour_features(
    batch: TrajectoryBatch, candidates: np.ndarray, descriptor: EnvDescriptor
) -> tuple[np.ndarray, int]:
    """The novelty's features of every rollout: travel over the first ``w`` steps and speed at step ``w``.

    ``w`` is the shortest rollout among ``candidates`` (the skills with weight), so that every
    candidate is described over the same span. The speed is left out where the env declares none.

    :returns: (N, F) float64 features and ``w``.
    """
    window = common_window(batch, candidates)
    obs = batch.observations.double()  # (N, T, obs_dim)
    position = descriptor.position_dim
    assert position is not None, "the descriptor declares no position"
    features = [obs[:, window - 1, position] - obs[:, 0, position]]
    if descriptor.velocity_dim is not None:
        features.append(obs[:, window - 1, descriptor.velocity_dim])
    return torch.stack(features, dim=1).numpy(), window


def effective_share(log_weights: np.ndarray) -> float:
    """The selection's effective sample size (Kish) as a share of the skills it can pick: 1 = uniform."""
    finite = np.isfinite(log_weights)
    if finite.sum() == 0:
        return 0.0
    w = np.exp(log_weights[finite] - log_weights[finite].max())
    return float(w.sum() ** 2 / (w**2).sum() / finite.sum())


@dataclass
class BehaviourSelection(Extension):
    """Base of the selection terms that read a skill's behaviour from the env's position (not registered).

    It finds the env's descriptor once per env (a one-copy probe) and gives a clear error where the
    env declares no position; subclasses implement :meth:`Extension.selection_log_weights`.
    """

    _descriptor: EnvDescriptor | None = field(default=None, init=False, repr=False, compare=False)
    _shares: tuple[float, float] | None = field(default=None, init=False, repr=False, compare=False)

    def bind(self, trainer: HLSLTrainer) -> None:
        if trainer.env_template is not None:
            self.descriptor(trainer)

    def on_env_change(self) -> None:
        self._descriptor = None

    def descriptor(self, trainer: HLSLTrainer) -> EnvDescriptor:
        """The env's descriptor (a one-copy probe, once per env); a clear error without a position."""
        if self._descriptor is None:
            from sb3_hlsl.envs import env_descriptor, probe_batch_env

            with probe_batch_env(trainer.env_template_or_raise()) as probe:
                self._descriptor = env_descriptor(probe)
        if self._descriptor.position_dim is None:
            raise ExtensionError(
                f"{type(self).__name__} needs an env that declares where its position lives "
                "(hlsl_descriptor.position_dim, as CartPole-mod does); this env declares none: train without it"
            )
        return self._descriptor

    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        if self._shares is not None:
            record.log(self.name, "effective_share_before", self._shares[0])
            record.log(self.name, "effective_share_after", self._shares[1])
            self._shares = None


@register_extension
@dataclass
class Diversity(BehaviourSelection):
    """Add ``weight * novelty`` to the skill selection's log weights at levels ``bottom_level`` and up.

    The paper's selection gives the next data to skills that are long-lived and informative (KL),
    whatever they do; if most of them travel one way, the rare behaviours (the other direction,
    holding still) get little data and fade: seed 0's level 3 on CartPole-mod can go left but
    never right, in every phase (issue 23). Novelty is the rarity of a skill's behaviour among the
    scored grid skills (:func:`behaviour_novelty`): its travel over the first ``w`` steps and its
    speed at step ``w``, where ``w`` is the shortest rollout among the skills with weight, so that
    every candidate is described over the same span and a skill that falls does not look rare
    for falling. ``weight=1`` makes the selection roughly uniform over behaviours instead of
    skills. On CartPole-mod it is bimodal at 1.0 and at 0.3 alike (docs/upper-levels.md): a seed
    gets the richest repertoire measured (0.3 rescued seed 0's level 3) or a level whose KL falls
    to zero (3 of 5 seeds at 0.3, on top of the default recipe); with free bits no level
    collapses, at a cost in level-3 survival. Off by default.

    ``density="self"`` bounds the novelty at ``log N`` (:func:`behaviour_novelty`); the default,
    ``"leave_one_out"``, is what the measurements before 2026-12-23 used.

    Needs an env that declares its position (``hlsl_descriptor.position_dim``, as CartPole-mod
    does); the velocity feature is used where the env declares it.

    Logs per selection of a level it applies to: ``effective_share_before`` and ``_after``, the
    selection's effective sample size as a share of the candidate skills, without and with the
    novelty. It can fall: the data move to the few rare skills, which is what the novelty is for.

    :param weight: the novelty's weight in the log selection weights (> 0).
    :param bottom_level: the lowest level it applies to (>= 2); ``3``: the top level alone.
    :param density: ``"leave_one_out"`` (unbounded novelty) or ``"self"`` (each skill in its own
        density: novelty at most ``log N``).
    """

    name = "diversity"

    weight: float = 0.3
    bottom_level: int = 2
    density: str = "leave_one_out"

    def __post_init__(self) -> None:
        w = self.weight
        if isinstance(w, bool) or not isinstance(w, int | float) or not w > 0:
            raise ExtensionError(f"Diversity.weight must be > 0, got {w!r}")
        self.weight = float(w)
        if not is_int_at_least(self.bottom_level, 2):
            raise ExtensionError(f"Diversity.bottom_level must be a level >= 2, got {self.bottom_level!r}")
        if self.density not in ("leave_one_out", "self"):
            raise ExtensionError(f"Diversity.density must be 'leave_one_out' or 'self', got {self.density!r}")

    def selection_log_weights(
        self, trainer: HLSLTrainer, level: int, batch: TrajectoryBatch, log_weights: np.ndarray
    ) -> np.ndarray:
        if level < self.bottom_level:
            return log_weights
        descriptor = self.descriptor(trainer)
        candidates = np.isfinite(log_weights)  # (N,)
        if candidates.sum() < 2:
            return log_weights
        features, _ = behaviour_features(batch, candidates, descriptor)
        novelty = np.zeros(len(log_weights))
        novelty[candidates] = behaviour_novelty(features[candidates], leave_one_out=self.density == "leave_one_out")
        out = log_weights + self.weight * novelty
        self._shares = (effective_share(log_weights), effective_share(out))
        return out

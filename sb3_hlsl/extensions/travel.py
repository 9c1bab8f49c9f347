"""A selection term that favours skills which travel (not in the paper)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from sb3_hlsl.extensions.base import ExtensionError, is_int_at_least, register_extension
from sb3_hlsl.extensions.diversity import BehaviourSelection, common_window, effective_share
from sb3_hlsl.sampling.rollout import rollout

if TYPE_CHECKING:
    from torch import Tensor

    from sb3_hlsl.envs.base import BatchEnv
    from sb3_hlsl.model.hierarchy import SkillHierarchy
    from sb3_hlsl.sampling.data import TrajectoryBatch
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer


def average_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 0..N-1 of ``values`` (ascending), ties sharing their mean rank: a selection that no scale moves."""
    values = np.asarray(values, dtype=np.float64)
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    ranks[order] = np.arange(len(values), dtype=np.float64)
    _, inverse = np.unique(values, return_inverse=True)
    sums = np.bincount(inverse, weights=ranks)
    counts = np.bincount(inverse)
    return (sums / counts)[inverse]


def travel_distance(
    batch: TrajectoryBatch, candidates: np.ndarray, dims: Sequence[int], survivors_only: bool = False
) -> np.ndarray:
    """(N,) straight-line distance the body moves in ``dims`` over a window of the rollouts.

    The window is the candidates' common one (:func:`common_window`) or, with ``survivors_only``,
    the level's whole horizon, and a rollout that ends before it counts as not moving: only travel a
    level above could chain (a skill still up at its end) is rewarded, and every survivor ranks
    above every faller.
    """
    window = batch.horizon if survivors_only else common_window(batch, candidates)
    body = batch.observations[:, :, list(dims)].double()  # (N, T, D): D = 1 (x) or 2 (x-y)
    travel = torch.linalg.vector_norm(body[:, window - 1] - body[:, 0], dim=-1)  # (N,)
    if survivors_only:
        travel = torch.where(batch.lengths == window, travel, torch.zeros_like(travel))
    return travel.numpy()


def travel_rank(travel: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """(N,) the candidates' rank of ``travel`` scaled to [0, 1] (0: the stillest); 0 for the others."""
    rank = np.zeros(len(travel))
    rank[candidates] = average_ranks(travel[candidates]) / (candidates.sum() - 1)
    return rank


def survivor_rank(travel: np.ndarray, candidates: np.ndarray, survived: np.ndarray) -> np.ndarray:
    """(N,) 0 for every faller; the k surviving candidates ranked among themselves, 1/k (stillest) .. 1.

    Where few candidates survive, :func:`travel_rank` gives the fallers (tied at no travel) their
    mean rank and the survivors the top few ranks, so it weighs survival, hardly travel: with 10
    survivors of 169 a faller gets 0.47, every survivor 0.95-1.0. Ranked among themselves, the
    survivors spread over the whole scale, the stillest survivor barely above a faller.
    """
    keep = candidates & survived
    rank = np.zeros(len(travel))
    if keep.any():
        rank[keep] = (average_ranks(travel[keep]) + 1.0) / keep.sum()
    return rank


def hold_primitives(
    hierarchy: SkillHierarchy, codes: Tensor, env: BatchEnv, steps: int | None = None
) -> TrajectoryBatch:
    """(B,) level-1 codes, each held from reset for ``steps`` (None: level 2's horizon), argmax, stopping at a fall.

    Held, a primitive is a whole gait. Level 2's horizon is the span level 2 chains primitives over
    (computed from the config, so that a one-level hierarchy has it too).
    """
    config = hierarchy.config
    n_steps = steps if steps is not None else config.n_chunks * config.chunk_length
    batch, _ = rollout(hierarchy, 1, codes, env, n_steps=n_steps)
    return batch


def weighted_mean(values: np.ndarray, log_weights: np.ndarray) -> float:
    """The mean of ``values`` under the selection's weights ``exp(log_weights)`` (``-inf``: left out)."""
    keep = np.isfinite(log_weights)
    w = np.exp(log_weights[keep] - log_weights[keep].max())
    return float((w * values[keep]).sum() / w.sum())


@register_extension
@dataclass
class Travel(BehaviourSelection):
    """Add ``weight * rank(travel) / (n - 1)`` to the selection log weights of levels ``bottom_level``..``top_level``.

    The paper's selection rewards staying alive (the length weights, the tail weight) and being
    informative (the KL), and nothing in it rewards moving: on Hopper-v5 every level of every seed
    ends standing in place, covering the 2 x-cells random actions cover (issue 22's coverage
    target is 3x). METRA and LSD reach coverage by rewarding, in effect, distance in the torso's
    x-y; this term is the selection's analogue. A candidate's travel is the straight-line distance its
    body covers over the first ``w`` steps in the env's coverage dimensions (torso x, or x-y;
    CartPole's cart x), ``w`` the shortest candidate rollout (:func:`common_window`), so that falling
    forward does not count as travel and a long life is not counted twice.

    The term is a rank, not a distance: it is bounded (the farthest candidate weighs ``e**weight``
    times the stillest, all else equal) and means the same on every env, whatever its units, so it
    never hands a whole selection to one outlier (what the unbounded diversity novelty did on
    Hopper). It keeps pressing as long as the candidates differ at all (also on noise, where a
    level's skills all do the same). Measured on Hopper-v5 seeds 0-2 (docs/envs.md): level 2 learns
    to travel on two seeds, and level 3 then stands on none; with ``survivors_only`` at levels 2-3
    level 2 ends down on every seed, and at level 3 alone the survivors it ranks stand within
    about 0.2 m of their start over 490 steps; at level 1 alone fewer of the finished primitives
    stay up when held (on two of three seeds under either ranking) and no level 3 stands. Off by
    default.

    Logs per selection it applies to: ``effective_share_before`` / ``_after`` (as
    :class:`~sb3_hlsl.extensions.diversity.Diversity`) and ``travel_before`` / ``_after``, the mean
    travel under the selection's weights without and with the term (the term can only raise it).

    :param weight: the log weight of the farthest candidate over the stillest (> 0); 3.0: 20x.
    :param bottom_level: the lowest level it applies to (>= 2); ``3``: the top level alone.
    :param top_level: the highest level it applies to (None: every level from ``bottom_level`` up);
        ``2``: level 2 alone, so that level 3 chains travelling skills under the paper's selection.
    :param survivors_only: count travel only in rollouts that last the level's whole horizon, over
        that horizon (:func:`travel_distance`); a rollout that ends early counts as not moving. So
        the term also ranks every survivor above every faller, where the default span (the
        shortest candidate's) ignores what happens after the first fall.
    :param survivor_ranks: with ``survivors_only``: rank the survivors among themselves
        (:func:`survivor_rank`: every faller 0, the k survivors 1/k .. 1), so the term weighs how far
        a survivor travels rather than that it survived; False: :func:`travel_rank` over every
        candidate, the fallers tied at no travel.
    :param primitive_steps: at level 1 (``bottom_level=1``): how many steps each scored primitive
        code is held from reset to measure its travel (None: level 2's horizon, the span level 2
        chains primitives over). Level 1's own data are pairs in states other skills reached, not
        sequences, so there is no travel to read from them; this probe rollout is its own (its env
        steps count in the run's). Held from reset, a primitive is a whole gait: the term then
        favours the codes whose gait moves the body (with ``survivors_only``: and stays up).
    """

    name = "travel"

    weight: float = 3.0
    bottom_level: int = 2
    top_level: int | None = None
    survivors_only: bool = False
    survivor_ranks: bool = False
    primitive_steps: int | None = None
    _travel: tuple[float, float] | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        w = self.weight
        if isinstance(w, bool) or not isinstance(w, int | float) or not w > 0:
            raise ExtensionError(f"Travel.weight must be > 0, got {w!r}")
        self.weight = float(w)
        if not is_int_at_least(self.bottom_level, 1):
            raise ExtensionError(f"Travel.bottom_level must be a level >= 1, got {self.bottom_level!r}")
        if self.top_level is not None and not is_int_at_least(self.top_level, self.bottom_level):
            raise ExtensionError(
                f"Travel.top_level must be None or a level >= bottom_level={self.bottom_level}, got {self.top_level!r}"
            )
        if self.primitive_steps is not None and not is_int_at_least(self.primitive_steps, 2):
            raise ExtensionError(f"Travel.primitive_steps must be None or >= 2 steps, got {self.primitive_steps!r}")
        if not isinstance(self.survivors_only, bool):
            raise ExtensionError(f"Travel.survivors_only must be True or False, got {self.survivors_only!r}")
        if not isinstance(self.survivor_ranks, bool):
            raise ExtensionError(f"Travel.survivor_ranks must be True or False, got {self.survivor_ranks!r}")
        if self.survivor_ranks and not self.survivors_only:
            raise ExtensionError(
                "Travel.survivor_ranks ranks the skills that last the horizon: set survivors_only=True too"
            )

    def selection_log_weights(
        self, trainer: HLSLTrainer, level: int, batch: TrajectoryBatch, log_weights: np.ndarray
    ) -> np.ndarray:
        if level < self.bottom_level or (self.top_level is not None and level > self.top_level):
            return log_weights
        dims = self.descriptor(trainer).behaviour_dims
        candidates = np.isfinite(log_weights)  # (N,)
        if candidates.sum() < 2:
            return log_weights
        if level == 1:
            batch = self.primitive_probe(trainer, batch)
        travel = travel_distance(batch, candidates, dims, self.survivors_only)  # (N,)
        if self.survivor_ranks:
            survived = (batch.lengths == batch.horizon).numpy()  # (N,)
            out = log_weights + self.weight * survivor_rank(travel, candidates, survived)
        else:
            out = log_weights + self.weight * travel_rank(travel, candidates)
        self._shares = (effective_share(log_weights), effective_share(out))
        self._travel = (weighted_mean(travel, log_weights), weighted_mean(travel, out))
        return out

    def primitive_probe(self, trainer: HLSLTrainer, pairs: TrajectoryBatch) -> TrajectoryBatch:
        """Each scored primitive code of ``pairs`` held from reset for ``primitive_steps`` (argmax, stop at a fall)."""
        if pairs.skills is None:
            raise ValueError("level 1's scored pair sets carry no codes (TrajectoryBatch.skills)")
        probe = hold_primitives(trainer.hierarchy, pairs.skills, trainer.env_batch(len(pairs)), self.primitive_steps)
        trainer.count_env_steps(probe.n_steps)
        return probe

    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        super().on_iteration_end(trainer, phase, record)
        if self._travel is not None:
            record.log(self.name, "travel_before", self._travel[0])
            record.log(self.name, "travel_after", self._travel[1])
            self._travel = None

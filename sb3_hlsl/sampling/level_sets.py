"""Trajectory sets of a level >= 2 iteration (docs/algorithm.md, sections 3.2 and 4), all in ONE batched rollout.

Per start variant (from reset, or after a warm-up by an old model) an iteration needs one argmax
set and, when annealing, three repulsion sets of the selected skills. The warm-ups run first
(one batched old-model rollout per variant); then every copy of every set runs together.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.sampling.context import SamplingContext
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.rollout import rollout, warm_up_in_place, warm_up_states


@dataclass(frozen=True)
class StartVariant:
    """Where the rollouts of a set start.

    ``warm_level`` None: from reset. Otherwise the old model first runs a random grid skill of
    ``warm_level`` for ``warm_top_steps`` top-level periods (None = its full horizon) and the
    rollout starts where it ended (reset if it fell). ``share`` < 1 warms up only that random share
    of the rows and starts the rest from reset (``TrainSettings.warm_start_share``); the reference's
    variants all have share 1.
    """

    warm_level: int | None = None
    warm_top_steps: int | None = None
    share: float = 1.0

    @property
    def name(self) -> str:
        if self.warm_level is None:
            return "reset"
        steps = "" if self.warm_top_steps is None else f"x{self.warm_top_steps}"
        share = "" if self.share == 1.0 else f"@{self.share:g}"
        return f"warm{self.warm_level}{steps}{share}"


FROM_RESET = StartVariant()


@dataclass(frozen=True)
class SetLayout:
    """How the rows of an iteration's sets are labelled in ``TrajectoryBatch.source``, both ways.

    Each start variant has ``1 + n_repulsion_sets`` sets: set 0 is the argmax set, sets 1.. the
    repulsion sets. A row's label is ``variant * sets_per_variant + set``; the filters read it
    back through :meth:`argmax_rows` / :meth:`repulsion_rows`, so the layout is written once.
    """

    n_variants: int
    n_repulsion_sets: int

    @property
    def sets_per_variant(self) -> int:
        return 1 + self.n_repulsion_sets

    def labels(self, rows_per_set: int) -> Tensor:
        """(n_variants * sets_per_variant * rows_per_set,) labels, set by set in variant order."""
        return torch.arange(self.n_variants * self.sets_per_variant).repeat_interleave(rows_per_set)

    def is_argmax(self, source: np.ndarray) -> np.ndarray:
        """(B,) bool: the row belongs to an argmax set (of any variant)."""
        return source % self.sets_per_variant == 0

    def argmax_rows(self, source: np.ndarray, variant: int) -> np.ndarray:
        """Row indices of ``variant``'s argmax set."""
        return np.flatnonzero(source == variant * self.sets_per_variant)

    def repulsion_rows(self, source: np.ndarray, variant: int) -> np.ndarray:
        """Row indices of ``variant``'s repulsion sets."""
        return np.flatnonzero((source // self.sets_per_variant == variant) & ~self.is_argmax(source))


def start_states(
    ctx: SamplingContext, variant: StartVariant, n: int
) -> tuple[np.ndarray | None, np.ndarray | None, int]:
    """Start states for ``n`` copies: (states, usable mask, warm-up env steps); (None, None, 0) for reset.

    ``ctx.old`` runs the warm-ups on grid skills drawn by ``ctx.grid_codes``. With ``variant.share``
    < 1 only a random subset of the copies is warmed up (one old-model rollout of that subset); the
    others are marked unusable, so they start from reset.
    """
    if variant.warm_level is None:
        return None, None, 0
    if ctx.old is None:
        raise ValueError(f"start variant {variant.name} needs an old model")
    codes = ctx.grid_codes(n)
    if variant.share >= 1.0:
        return warm_up_states(
            ctx.old, variant.warm_level, codes, ctx.env_factory(n), variant.warm_top_steps, ctx.generator
        )
    warm = np.flatnonzero(ctx.rng.random(n) < variant.share)  # the rows that start warm
    if len(warm) == 0:
        return None, None, 0
    states, ok, steps = warm_up_states(
        ctx.old, variant.warm_level, codes[torch.from_numpy(warm)], ctx.env_factory(len(warm)),
        variant.warm_top_steps, ctx.generator,
    )
    all_states = np.zeros((n, states.shape[1]), dtype=states.dtype)
    usable = np.zeros(n, dtype=bool)
    all_states[warm], usable[warm] = states, ok
    return all_states, usable, steps


def sample_level_sets(
    ctx: SamplingContext,
    level: int,
    skills: Tensor,
    variants: Sequence[StartVariant],
    n_repulsion_sets: int,
    *,
    replace_prob: float = 0.0,
    repulsion_replace_prob: float = 0.0,
) -> tuple[TrajectoryBatch, int]:
    """Sample every set of an iteration; rows are labelled by :class:`SetLayout`.

    Set 0 of each variant is the argmax set (``replace_prob`` 0; 1 makes it the random-sub-skill
    set), sets 1.. are repulsion sets, whose sub-skill choices are replaced with
    ``repulsion_replace_prob`` (the trainer passes ``TrainSettings.repulsion_prob``; it must be
    given when ``n_repulsion_sets`` > 0). Returns (batch, env steps).
    """
    if n_repulsion_sets > 0 and not repulsion_replace_prob > 0:
        raise ValueError("repulsion sets need repulsion_replace_prob > 0 (TrainSettings.repulsion_prob)")
    n = skills.shape[0]
    layout = SetLayout(len(variants), n_repulsion_sets)
    per_variant = layout.sets_per_variant
    total = len(variants) * per_variant * n
    z = skills.repeat(len(variants) * per_variant, 1)  # (total, latent)
    prob = torch.tensor(
        [replace_prob if s == 0 else repulsion_replace_prob for _ in variants for s in range(per_variant)]
    ).repeat_interleave(n)
    source = layout.labels(n)
    states: np.ndarray | None = None
    usable = np.zeros(total, dtype=bool)  # rows that start from a warm-up's end (the rest are reset)
    env_steps = 0
    warm = any(v.warm_level is not None for v in variants)
    if warm and ctx.grid is None:
        raise ValueError("warm-up start variants need the latent grid to draw their old-model skills from")
    if warm and not ctx.state_access:
        return _sample_warm_in_place(ctx, level, z, prob, source, variants, per_variant * n)
    if warm:
        chunks: list[np.ndarray | None] = []
        for k, variant in enumerate(variants):
            rows = slice(k * per_variant * n, (k + 1) * per_variant * n)
            s, ok, steps = start_states(ctx, variant, per_variant * n)
            env_steps += steps
            chunks.append(s)
            if ok is not None:
                usable[rows] = ok
        state_dim = next((c.shape[1] for c in chunks if c is not None), None)
        if state_dim is not None:  # None: a partial-share variant drew no warm row
            states = np.concatenate(
                [c if c is not None else np.zeros((per_variant * n, state_dim)) for c in chunks]
            )
    batch, _ = rollout(
        ctx.hierarchy,
        level,
        z,
        ctx.env_factory(total),
        replace_prob=prob,
        start_states=states,
        start_mask=None if states is None else usable,
        generator=ctx.generator,
    )
    batch.source = source
    return batch, env_steps + batch.n_steps


def _sample_warm_in_place(
    ctx: SamplingContext,
    level: int,
    z: Tensor,
    prob: Tensor,
    source: Tensor,
    variants: Sequence[StartVariant],
    rows_per_variant: int,
) -> tuple[TrajectoryBatch, int]:
    """:func:`sample_level_sets` on an env without state access: warm-ups run in the sampling env itself.

    Each warm variant's old-model skills run on its own rows of the one env batch (the others
    wait), then the sampled skills continue those copies where the warm-ups left them; rows whose
    warm-up fell, rows outside a partial share and reset variants start from reset. The same
    start distribution as the state-setting path, without writing a state.
    """
    assert ctx.old is not None or all(v.warm_level is None for v in variants)
    total = z.shape[0]
    env = ctx.env_factory(total)
    usable = np.zeros(total, dtype=bool)
    env_steps = 0
    for k, variant in enumerate(variants):
        if variant.warm_level is None:
            continue
        if ctx.old is None:
            raise ValueError(f"start variant {variant.name} needs an old model")
        codes = torch.zeros(total, z.shape[1])
        rows = np.zeros(total, dtype=bool)
        block = slice(k * rows_per_variant, (k + 1) * rows_per_variant)
        codes[block] = ctx.grid_codes(rows_per_variant)
        chosen = np.ones(rows_per_variant, dtype=bool)
        if variant.share < 1.0:
            chosen = ctx.rng.random(rows_per_variant) < variant.share
        rows[block] = chosen
        if not rows.any():
            continue
        ok, steps = warm_up_in_place(ctx.old, variant.warm_level, codes, env, rows, variant.warm_top_steps,
                                     ctx.generator)
        usable |= ok
        env_steps += steps
    batch, _ = rollout(
        ctx.hierarchy, level, z, env, replace_prob=prob, continue_mask=usable, generator=ctx.generator
    )
    batch.source = source
    return batch, env_steps + batch.n_steps

"""Algorithm hyper-parameters of HLSL training (docs/algorithm.md, section 3), the reference's values as defaults.

This dataclass is the one home of every algorithm setting and its default: ``HLSL`` takes it as
``settings=TrainSettings(...)`` or builds it from flat keyword arguments named by its fields.
The ``fix_*`` flags select the fixed behaviour for the reference bugs listed in
``docs/deviations.md`` (all True by default; False replicates the reference).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class TrainSettings:
    """Everything the schedule engine needs besides the architecture and the schedule.

    :param grid_points_per_dim: percentile grid points per latent dimension (20 -> 400 skills).
    :param n_selected: size of the selected-skill list S per iteration (reference: the grid size, 400).
    :param learning_rate: Adam learning rate (5e-3).
    :param batch_size: VAE minibatch size (8).
    :param grad_clip_value: element-wise gradient clamp applied first (100).
    :param grad_clip_norm: global L2-norm clip applied after the clamp (500).
    :param primitive_random_sequences: random-action sequences of the first primitive data (240).
    :param primitive_rounds: rounds of [skill block, filler block] in the non-bootstrap sampler (20).
    :param primitive_block: steps per block in that sampler (5).
    :param bootstrap_buffer: old-model steps collected per skill in the bootstrap sampler (600).
    :param bootstrap_level2_share: share of skills whose bootstrap states come from level 2 (0.4).
    :param repulsion_prob: probability that a top-level sub-skill choice is replaced by a N(0, I)
        draw in the repulsion sets (0.5).
    :param logistic_epochs_primitive: epochs when training on all four primitive sets (5).
    :param bootstrap_initial_epochs: epochs on the first bootstrapped primitive data (5).
    :param logistic_epochs_level: epochs of the annealed level >= 2 iterations (8).
    :param argmax_percentile: percentile of the from-reset argmax lengths that sets the cutoff (50).
    :param warm_percentile: percentile for warm-up variants, capped by the from-reset cutoff (80).
    :param length_floor_ratio: the length floor of the selection weights is
        min(median, ratio * horizon): 50 of 70 at level 2, 350 of 490 at level 3 (5/7).
    :param selection_warmup_top_steps: top-level periods of the old-model warm-up before a
        bootstrapped selection rollout (3, i.e. 147 steps at level 3).
    :param warmup_top_steps: top-level periods of the bootstrap-level warm-ups of the level >= 2
        variants (4 and 7, i.e. 196 and 343 steps at level 3).
    :param fix_mask_padding: bug a, mask padded positions out of the loss.
    :param fix_cap_edge_flips: bug b, cap the bootstrap edge flips at the 10 edge slots.
    :param fix_full_grid_draws: bug d, draw warm-up grid codes over the full grid and drop a random
        surplus of the resampled list instead of its trailing grid points.
    :param fix_random_bootstrap_split: bug e, randomise which skills use level-2 bootstrap states.
    :param skip_discarded_sampling: bug g, do not sample data that would be thrown away.
    :param free_bits: per-dimension KL floor ("free bits", nats) of the ELBO at levels >= 2: each
        latent dimension's KL counts as ``max(KL_d, free_bits)``, so the loss stops pushing a
        dimension's posterior onto the prior below it, against the collapse of one dimension
        (docs/deviations.md). The skill selection's KL is never clamped. 0: the reference (its KL
        tolerance is 0).
    :param free_bits_top_level: the highest level ``free_bits`` applies to (levels 2 .. this one);
        None: every level >= 2. ``2`` keeps level 2's dimensions alive and leaves level 3 the
        reference's loss (docs/deviations.md).
    :param beta_target: the weight of the KL term at levels >= 2 once annealed (the logistic schedule
        rises to it; the constant phases use it): below 1 the ELBO trades less information for
        prior fit, against the collapse of one dimension (docs/deviations.md). 1: the reference.
    :param warm_start_share: share of the rollouts of a level >= 2 phase that is not bootstrapped
        (every phase of the top level, and level 2 before level 3 exists) that start where a random
        grid skill of the same level (the phase-start model, its full horizon) left the cart,
        instead of from reset. Those phases otherwise never see a state another skill handed
        over, which is what chaining skills through ``SkillWrapper`` asks of them
        (docs/deviations.md). The data size is unchanged. 0: the reference (from reset only).
    :param diversity_weight: at levels >= 2, the skill selection's log weights also get
        ``diversity_weight * novelty``, the rarity of each skill's behaviour (its travel and speed
        over the shortest candidate's span) among the scored skills
        (:func:`~sb3_hlsl.sampling.selection.behaviour_novelty`), so rare behaviours keep getting
        data; 1 makes the selection about uniform over behaviours.
        Needs an env that declares a position (CartPole-mod does); elsewhere it is an error.
        0: the reference (docs/deviations.md).
    :param composition_guard: in the primitive retrainings (level-1 phases bootstrapped on a higher
        level), undo an iteration whose new primitives leave level 2 less than this share of its
        success at the phase start (level 2's grid, argmax from fixed reset states). A primitive
        retraining can break what level 2 composes while every 7-step primitive still succeeds
        (phase 10 of 2 of 4 default runs, healed by the next level-2 phase; and 2 option runs,
        never healed: docs/benchmarks.md). The undone iteration's data are trained on again.
        0: off, the reference (docs/deviations.md).
    """

    grid_points_per_dim: int = 20
    n_selected: int | None = None
    learning_rate: float = 5e-3
    batch_size: int = 8
    grad_clip_value: float = 100.0
    grad_clip_norm: float = 500.0
    primitive_random_sequences: int = 240
    primitive_rounds: int = 20
    primitive_block: int = 5
    bootstrap_buffer: int = 600
    bootstrap_level2_share: float = 0.4
    repulsion_prob: float = 0.5
    logistic_epochs_primitive: int = 5
    bootstrap_initial_epochs: int = 5
    logistic_epochs_level: int = 8
    argmax_percentile: float = 50.0
    warm_percentile: float = 80.0
    length_floor_ratio: float = 5.0 / 7.0
    selection_warmup_top_steps: int = 3
    warmup_top_steps: tuple[int, ...] = (4, 7)
    fix_mask_padding: bool = True
    fix_cap_edge_flips: bool = True
    fix_full_grid_draws: bool = True
    fix_random_bootstrap_split: bool = True
    skip_discarded_sampling: bool = True
    free_bits: float = 0.0
    free_bits_top_level: int | None = None
    beta_target: float = 1.0
    warm_start_share: float = 0.0
    diversity_weight: float = 0.0
    composition_guard: float = 0.0

    def __post_init__(self) -> None:
        positive_ints = (
            "grid_points_per_dim", "batch_size", "primitive_random_sequences", "primitive_rounds",
            "primitive_block", "bootstrap_buffer", "logistic_epochs_primitive", "bootstrap_initial_epochs",
            "logistic_epochs_level", "selection_warmup_top_steps",
        )
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.n_selected is not None and self.n_selected < 1:
            raise ValueError(f"n_selected must be None or >= 1, got {self.n_selected!r}")
        for name in ("learning_rate", "grad_clip_value", "grad_clip_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("bootstrap_level2_share", "repulsion_prob", "length_floor_ratio", "warm_start_share",
                     "composition_guard"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not self.free_bits >= 0.0:
            raise ValueError(f"free_bits must be >= 0 (nats per latent dimension), got {self.free_bits!r}")
        if not self.diversity_weight >= 0.0:
            raise ValueError(f"diversity_weight must be >= 0, got {self.diversity_weight!r}")
        if not 0.0 < self.beta_target <= 1.0:
            raise ValueError(f"beta_target must be in (0, 1], got {self.beta_target!r}")
        top = self.free_bits_top_level
        if top is not None and (isinstance(top, bool) or not isinstance(top, int) or top < 2):
            raise ValueError(f"free_bits_top_level must be None or a level >= 2, got {top!r}")
        for name in ("argmax_percentile", "warm_percentile"):
            if not 0.0 <= getattr(self, name) <= 100.0:
                raise ValueError(f"{name} must be in [0, 100], got {getattr(self, name)!r}")
        if not self.warmup_top_steps or any(int(n) < 1 for n in self.warmup_top_steps):
            raise ValueError(f"warmup_top_steps must be positive integers, got {self.warmup_top_steps!r}")
        # A saved model's settings come back from JSON with lists: keep the dataclass hashable.
        object.__setattr__(self, "warmup_top_steps", tuple(int(n) for n in self.warmup_top_steps))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

"""Algorithm hyper-parameters of HLSL training (docs/algorithm.md, section 3), the reference's values as defaults.

This dataclass is the one home of every algorithm setting and its default: ``HLSL`` takes it as
``settings=TrainSettings(...)`` or builds it from flat keyword arguments named by its fields.
The ``fix_*`` flags select the fixed behaviour for the reference bugs listed in
``docs/deviations.md`` (all True by default; False replicates the reference). Options beyond the
paper are not settings but extensions (:mod:`sb3_hlsl.extensions`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal, get_args

from sb3_hlsl.sampling.filtering import LENGTH_TIES, LengthTies

#: how the first primitive data draw their actions (TrainSettings.random_actions)
RandomActions = Literal["uniform", "held"]
RANDOM_ACTIONS: tuple[str, ...] = get_args(RandomActions)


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
    :param random_actions: how the first primitive data draw their actions. "uniform" (the paper):
        a fresh uniform draw every step. "held": one uniform draw per sequence, held for all its
        steps. A Gaussian decoder's mean under a code is the average of the actions the code
        explains, and 20 fresh draws average near the box's centre, so from "uniform" data the
        first skills push weakly (per-code means within about +-0.5 of a [-1, 1] box) and no
        later phase widens them; "held" sequences differ by their action, so the codes span the
        box. None (the default): "held" for a ``Box`` action space, "uniform" for ``Discrete``,
        so CartPole runs are the reference's bit for bit (docs/deviations.md, section 6, item 7).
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
    :param length_ties: how the length filters treat trajectories tied at the cutoff. "keep" (the
        reference code) keeps every length ``>=`` the cutoff, so ties keep more than the percentile
        says; "split" breaks ties at random first, so a median cut keeps the paper's "top half by
        length". It matters where lengths tie en masse: with no early ends (Pendulum, Mountain Car)
        every trajectory lasts the horizon and "keep" trains on all of them. None (the default):
        "split" for a ``Box`` action space, which has no reference behaviour to stay identical to,
        and "keep" for ``Discrete`` actions, so CartPole runs are the reference's bit for bit
        (docs/deviations.md, section 6, item 6).
    :param length_floor_ratio: the length floor of the selection weights is
        min(median, ratio * horizon): 50 of 70 at level 2, 350 of 490 at level 3 (5/7).
    :param selection_warmup_top_steps: top-level periods of the old-model warm-up before a
        bootstrapped selection rollout (3, i.e. 147 steps at level 3).
    :param warmup_top_steps: top-level periods of the bootstrap-level warm-ups of the level >= 2
        variants (4 and 7, i.e. 196 and 343 steps at level 3).

    Reference-bug fixes (docs/deviations.md, section 1), grouped at the end: True (the default)
    fixes the bug, False replicates the reference (:meth:`with_reference_bugs` sets all five):

    :param fix_mask_padding: bug a, mask padded positions out of the loss.
    :param fix_cap_edge_flips: bug b, cap the bootstrap edge flips at the 10 edge slots.
    :param fix_full_grid_draws: bug d, draw warm-up grid codes over the full grid and drop a random
        surplus of the resampled list instead of its trailing grid points.
    :param fix_random_bootstrap_split: bug e, randomise which skills use level-2 bootstrap states.
    :param skip_discarded_sampling: bug g, do not sample data that would be thrown away.
    """

    grid_points_per_dim: int = 20
    n_selected: int | None = None
    learning_rate: float = 5e-3
    batch_size: int = 8
    grad_clip_value: float = 100.0
    grad_clip_norm: float = 500.0
    primitive_random_sequences: int = 240
    random_actions: RandomActions | None = None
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
    length_ties: LengthTies | None = None
    length_floor_ratio: float = 5.0 / 7.0
    selection_warmup_top_steps: int = 3
    warmup_top_steps: tuple[int, ...] = (4, 7)
    # --- reference-bug fixes: True fixes the bug, False replicates the reference ---
    fix_mask_padding: bool = True
    fix_cap_edge_flips: bool = True
    fix_full_grid_draws: bool = True
    fix_random_bootstrap_split: bool = True
    skip_discarded_sampling: bool = True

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
        for name in ("bootstrap_level2_share", "repulsion_prob", "length_floor_ratio"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        for name in ("argmax_percentile", "warm_percentile"):
            if not 0.0 <= getattr(self, name) <= 100.0:
                raise ValueError(f"{name} must be in [0, 100], got {getattr(self, name)!r}")
        if self.length_ties is not None and self.length_ties not in LENGTH_TIES:
            raise ValueError(
                f"length_ties must be None, 'keep' or 'split', got {self.length_ties!r} "
                "(None: 'split' for Box actions, 'keep' for Discrete)"
            )
        if self.random_actions is not None and self.random_actions not in RANDOM_ACTIONS:
            raise ValueError(
                f"random_actions must be None, 'uniform' or 'held', got {self.random_actions!r} "
                "(None: 'held' for Box actions, 'uniform' for Discrete)"
            )
        if not self.warmup_top_steps or any(int(n) < 1 for n in self.warmup_top_steps):
            raise ValueError(f"warmup_top_steps must be positive integers, got {self.warmup_top_steps!r}")
        # A saved model's settings come back from JSON with lists: keep the dataclass hashable.
        object.__setattr__(self, "warmup_top_steps", tuple(int(n) for n in self.warmup_top_steps))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def resolved_length_ties(self, continuous: bool) -> LengthTies:
        """``length_ties`` with None resolved: "split" for continuous (Box) actions, "keep" for discrete."""
        if self.length_ties is not None:
            return self.length_ties
        return "split" if continuous else "keep"

    def resolved_random_actions(self, continuous: bool) -> RandomActions:
        """``random_actions`` with None resolved: "held" for continuous (Box) actions, "uniform" for discrete."""
        if self.random_actions is not None:
            return self.random_actions
        return "held" if continuous else "uniform"

    @classmethod
    def with_reference_bugs(cls, **fields: Any) -> TrainSettings:
        """The reference implementation's behaviour: every ``fix_*`` flag (and ``skip_discarded_sampling``) False."""
        return cls(**{**dict.fromkeys(REFERENCE_BUG_FIXES, False), **fields})


#: the fields that fix the reference's bugs (docs/deviations.md, section 1); all True by default
REFERENCE_BUG_FIXES = (
    "fix_mask_padding", "fix_cap_edge_flips", "fix_full_grid_draws", "fix_random_bootstrap_split",
    "skip_discarded_sampling",
)

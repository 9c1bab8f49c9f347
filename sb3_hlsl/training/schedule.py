"""The training schedule as data (docs/algorithm.md, section 4).

A schedule is a list of :class:`Phase` entries. Each phase trains ONE level for a few
"compression iterations" (select skills -> sample -> filter -> train); the first
``annealed_iterations`` of them use repulsion data and a logistic KL schedule, the rest keep only
argmax data with beta = 1. Lower levels are retrained on data bootstrapped from higher levels, so
the levels keep agreeing with each other as the hierarchy grows.

``default_schedule()`` is the 19-phase schedule of the reference implementation;
``build_schedule(n_levels, ...)`` makes the same shape for any number of levels.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal, cast

OldModel = Literal["phase_start", "cycle_start"]


@dataclass(frozen=True)
class Phase:
    """One call of a level's training routine.

    :param level: the level trained (1 = primitive).
    :param iterations: compression iterations C.
    :param annealed_iterations: the first L iterations use repulsion data and a logistic beta
        (level 1: iterations ``c < L`` keep all four data sets; after that only argmax data, beta 1).
    :param bootstrap: the level whose (old-model) rollouts provide the states this phase learns in,
        or None to start from reset (level 1 then uses random-action data to begin with).
    :param consolidate: keep beta = 1 throughout (the reference's full cycles for levels >= 2).
    :param initial_epochs: epochs of the first training call (reference: 3).
    :param const_epochs: epochs of the training calls with beta = 1 (reference: 10).
    :param old_model: which frozen copy provides warm-up/bootstrap rollouts: the model at the start
        of this phase, or at the start of the current cycle (level 2 in the full cycles).
    :param cycle: index of the cycle the phase belongs to (for logging and ``old_model``).
    :param beta_const: level 1 only: train with beta = 1 from the first iteration (late full cycles).
    """

    level: int
    iterations: int
    annealed_iterations: int
    bootstrap: int | None = None
    consolidate: bool = False
    initial_epochs: int = 3
    const_epochs: int = 10
    old_model: OldModel = "phase_start"
    cycle: int = -1
    beta_const: bool = False

    def validate(self, n_levels: int, index: int | None = None) -> None:
        where = f"schedule phase {index}" if index is not None else "phase"
        if not isinstance(self.level, int) or not 1 <= self.level <= n_levels:
            raise ValueError(f"{where}: level must be in [1, {n_levels}], got {self.level!r}")
        if not isinstance(self.iterations, int) or self.iterations < 1:
            raise ValueError(f"{where}: iterations must be a positive integer, got {self.iterations!r}")
        if not isinstance(self.annealed_iterations, int) or not 0 <= self.annealed_iterations <= self.iterations:
            raise ValueError(
                f"{where}: annealed_iterations must be in [0, iterations={self.iterations}], "
                f"got {self.annealed_iterations!r}"
            )
        if self.bootstrap is not None:
            if not isinstance(self.bootstrap, int) or not self.level < self.bootstrap <= n_levels:
                raise ValueError(
                    f"{where}: bootstrap must be None or a level above {self.level} and <= {n_levels}, "
                    f"got {self.bootstrap!r}"
                )
            if self.bootstrap < 2:
                raise ValueError(f"{where}: bootstrap level must be >= 2")
        if self.initial_epochs < 1 or self.const_epochs < 1:
            raise ValueError(f"{where}: epochs must be >= 1")
        if self.old_model not in ("phase_start", "cycle_start"):
            raise ValueError(f"{where}: old_model must be 'phase_start' or 'cycle_start', got {self.old_model!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def build_schedule(
    n_levels: int = 3,
    n_cycles: int = 4,
    n_level2_cycles: int = 2,
) -> list[Phase]:
    """The reference schedule's shape for ``n_levels`` levels.

    primitive; level 2; ``n_level2_cycles`` x [primitive bootstrapped on level 2, level 2]; then for
    every new top level k >= 3: level k, and ``n_cycles`` full cycles [primitive, levels 2..k-1,
    level k], all lower levels bootstrapped on level k. Cycles 0-1 anneal, later ones are short and
    constant (docs/algorithm.md, section 4). ``build_schedule(3)`` is the reference's 19 phases.
    """
    if n_levels < 1:
        raise ValueError(f"n_levels must be >= 1, got {n_levels}")
    phases = [Phase(level=1, iterations=7, annealed_iterations=5)]
    if n_levels == 1:
        return phases
    phases.append(Phase(level=2, iterations=4, annealed_iterations=3))
    for cycle in range(n_level2_cycles):
        phases.append(Phase(level=1, iterations=3, annealed_iterations=2, bootstrap=2, cycle=cycle))
        phases.append(Phase(level=2, iterations=4, annealed_iterations=3, cycle=cycle))
    cycle_index = n_level2_cycles
    for top in range(3, n_levels + 1):
        phases.append(Phase(level=top, iterations=4, annealed_iterations=3))
        for i in range(n_cycles):
            early = i <= 1  # the early cycles anneal, with repulsion data
            phases.append(
                Phase(
                    level=1,
                    iterations=5 if early else 3,
                    annealed_iterations=2 if early else 0,
                    bootstrap=top,
                    beta_const=not early,
                    cycle=cycle_index,
                )
            )
            for middle in range(2, top):
                phases.append(
                    Phase(
                        level=middle,
                        iterations=5 if early else 3,
                        annealed_iterations=2 if early else 0,
                        bootstrap=top,
                        consolidate=True,
                        old_model="cycle_start",
                        cycle=cycle_index,
                    )
                )
            phases.append(
                Phase(
                    level=top,
                    iterations=7 if early else 5,
                    annealed_iterations=3 if early else 0,
                    consolidate=True,
                    cycle=cycle_index,
                )
            )
            cycle_index += 1
    return phases


def default_schedule() -> list[Phase]:
    """The 19 phases of the reference implementation (3 levels)."""
    return build_schedule(3)


#: the settings the "quick" schedule pairs with: a 5 x 5 grid and small data sets (seconds on CartPole-mod).
#: ``HLSL(schedule="quick")`` starts from these instead of the paper's values where no setting is given.
QUICK_SETTINGS: dict[str, Any] = {"grid_points_per_dim": 5, "primitive_random_sequences": 40, "bootstrap_buffer": 200}


def top_level_trained(schedule: Sequence[Phase], phase_index: int) -> int:
    """The highest level trained by phases 0 .. ``phase_index`` of ``schedule`` (what a measurement can judge)."""
    return max(p.level for p in schedule[: phase_index + 1])


def quick_schedule(n_levels: int = 3) -> list[Phase]:
    """Every level trained, one short iteration per phase (smoke tests, demos, CI).

    Pair it with a small grid and few epochs (``HLSL(schedule="quick")`` uses :data:`QUICK_SETTINGS`).
    """
    phases = [Phase(level=1, iterations=1, annealed_iterations=0, initial_epochs=1, const_epochs=1)]
    for level in range(2, n_levels + 1):
        phases.append(Phase(level=level, iterations=1, annealed_iterations=0, initial_epochs=1, const_epochs=1))
        phases.append(
            Phase(level=1, iterations=1, annealed_iterations=0, bootstrap=level, initial_epochs=1, const_epochs=1)
        )
    return phases


def as_schedule(schedule: Sequence[Phase | Mapping[str, Any]] | Iterable[Phase], n_levels: int) -> list[Phase]:
    """Validate a user schedule (Phase objects or dicts of Phase fields) against ``n_levels``."""
    if isinstance(schedule, str | bytes):
        raise TypeError("as_schedule takes a list of phases; resolve schedule names first")
    phases: list[Phase] = []
    for index, entry in enumerate(schedule):
        if isinstance(entry, Mapping):
            unknown = set(entry) - set(Phase.__dataclass_fields__)
            if unknown:
                raise ValueError(f"schedule phase {index}: unknown fields {sorted(unknown)}")
            try:
                entry = Phase(**entry)
            except TypeError as exc:
                raise ValueError(f"schedule phase {index}: {exc}") from None
        if not isinstance(entry, Phase):
            raise TypeError(f"schedule phase {index} must be a Phase or a dict, got {type(entry).__name__}")
        entry.validate(n_levels, index)
        phases.append(entry)
    if not phases:
        raise ValueError("the schedule is empty: give at least one phase")
    for index, phase in enumerate(phases):
        needed = set(range(1, phase.level)) if phase.level > 1 else set()
        before = {p.level for p in phases[:index]}
        missing = needed - before
        if missing:
            raise ValueError(
                f"schedule phase {index} trains level {phase.level} before level(s) {sorted(missing)} "
                "were ever trained; train the levels bottom-up"
            )
        if phase.bootstrap is not None and phase.bootstrap not in before:
            raise ValueError(
                f"schedule phase {index} bootstraps on level {phase.bootstrap}, which is not trained before it"
            )
    return phases


SCHEDULE_NAMES = ("default", "quick")


@dataclass(frozen=True)
class ScheduleConfig:
    """Which named schedule to run, and its shape: the one home of the schedule's knobs.

    :param name: "default" (the reference's schedule, :func:`build_schedule`) or "quick" (every
        level, one short iteration a phase: :func:`quick_schedule`).
    :param n_cycles: "default" only: full cycles per new top level (None: the reference's 4).
    :param n_level2_cycles: "default" only: primitive/level-2 cycles before level 3 (None: the reference's 2).
    """

    name: str = "default"
    n_cycles: int | None = None
    n_level2_cycles: int | None = None

    def __post_init__(self) -> None:
        if self.name not in SCHEDULE_NAMES:
            raise ValueError(f"unknown schedule {self.name!r}: use 'default', 'quick' or a list of Phase entries")
        for field in ("n_cycles", "n_level2_cycles"):
            value = getattr(self, field)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"ScheduleConfig.{field} must be None or an integer >= 0, got {value!r}")
            if self.name != "default":
                raise ValueError(f"ScheduleConfig.{field} shapes the 'default' schedule only, not {self.name!r}")

    def phases(self, n_levels: int) -> list[Phase]:
        """The schedule's phases for ``n_levels`` levels."""
        if self.name == "quick":
            return quick_schedule(n_levels)
        shape = {k: v for k, v in (("n_cycles", self.n_cycles), ("n_level2_cycles", self.n_level2_cycles))
                 if v is not None}
        return build_schedule(n_levels, **shape)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def as_schedule_config(schedule: object) -> ScheduleConfig | None:
    """A schedule name, a :class:`ScheduleConfig` or its dict as a config; None for a list of phases."""
    if isinstance(schedule, ScheduleConfig):
        return schedule
    if isinstance(schedule, str):
        return ScheduleConfig(schedule)
    if isinstance(schedule, Mapping):
        unknown = sorted(set(schedule) - set(ScheduleConfig.__dataclass_fields__))
        if unknown:
            raise ValueError(f"ScheduleConfig has no field(s) {unknown}; its fields are "
                             f"{list(ScheduleConfig.__dataclass_fields__)}")
        return ScheduleConfig(**schedule)
    return None


def resolve_schedule(
    schedule: str | ScheduleConfig | Mapping[str, Any] | Sequence[Phase | Mapping[str, Any]],
    n_levels: int,
) -> list[Phase]:
    """A schedule name ("default", "quick"), a :class:`ScheduleConfig` or a list of phases -> validated phases."""
    config = as_schedule_config(schedule)
    if config is not None:
        return config.phases(n_levels)
    if not isinstance(schedule, Sequence):
        raise TypeError(f"schedule must be a name, a ScheduleConfig or a list of phases, got {type(schedule).__name__}")
    return as_schedule(cast("list[Phase | Mapping[str, Any]]", list(schedule)), n_levels)

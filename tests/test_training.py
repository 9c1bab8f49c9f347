"""The schedule (docs/algorithm.md, section 4) and the schedule engine HLSLTrainer (section 3) end to end.

Runs use tiny grids, few random sequences and one or two epochs, so a whole 3-level schedule
takes a few seconds on CartPole-mod; the assertions are about what the engine does (which
samplers run with which settings, which parameters change, what is counted, that a run resumes
exactly), not about how good the skills get.
"""

from __future__ import annotations

import copy
import io
import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

import sb3_hlsl.envs  # noqa: F401  (registers CartPole-mod)
import sb3_hlsl.training.trainer as trainer_mod
from sb3_hlsl.model import HierarchyConfig, SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.level_sets import FROM_RESET, StartVariant
from sb3_hlsl.training.loss import LossShaping
from sb3_hlsl.training.schedule import (
    Phase,
    ScheduleConfig,
    as_schedule,
    build_schedule,
    default_schedule,
    quick_schedule,
    resolve_schedule,
)
from sb3_hlsl.training.settings import TrainSettings
from sb3_hlsl.training.trainer import HLSLTrainer, IterationRecord, TrainerHooks
from sb3_hlsl.training.vae import NonFiniteLossError, make_optimizer, train_vae

torch.set_num_threads(1)

# --------------------------------------------------------------------------------------------
# the schedule as data

PS, CS = "phase_start", "cycle_start"

#: docs/algorithm.md, section 4, by hand: (level, C, L, bootstrap, consolidate, old model, beta const)
REFERENCE_TABLE = [
    (1, 7, 5, None, False, PS, False),  # 1  primitive, fresh model
    (2, 4, 3, None, False, PS, False),  # 2  h2
    (1, 3, 2, 2, False, PS, False),  # 3  primitive bootstrapped on h2
    (2, 4, 3, None, False, PS, False),  # 4  h2
    (1, 3, 2, 2, False, PS, False),  # 5
    (2, 4, 3, None, False, PS, False),  # 6
    (3, 4, 3, None, False, PS, False),  # 7  h3
    (1, 5, 2, 3, False, PS, False),  # 8  full cycle 0
    (2, 5, 2, 3, True, CS, False),  # 9
    (3, 7, 3, None, True, PS, False),  # 10
    (1, 5, 2, 3, False, PS, False),  # 11 full cycle 1
    (2, 5, 2, 3, True, CS, False),  # 12
    (3, 7, 3, None, True, PS, False),  # 13
    (1, 3, 0, 3, False, PS, True),  # 14 full cycle 2: short, constant beta
    (2, 3, 0, 3, True, CS, False),  # 15
    (3, 5, 0, None, True, PS, False),  # 16
    (1, 3, 0, 3, False, PS, True),  # 17 full cycle 3
    (2, 3, 0, 3, True, CS, False),  # 18
    (3, 5, 0, None, True, PS, False),  # 19
]


def row(p: Phase) -> tuple:
    return (p.level, p.iterations, p.annealed_iterations, p.bootstrap, p.consolidate, p.old_model, p.beta_const)


def test_default_schedule_is_the_reference_table():
    phases = default_schedule()
    assert [row(p) for p in phases] == REFERENCE_TABLE
    assert all(p.initial_epochs == 3 and p.const_epochs == 10 for p in phases)
    assert build_schedule(3) == phases
    assert as_schedule(phases, 3) == phases
    # cycles: phases 3-6 form two [primitive, h2] cycles, 8-19 four [primitive, h2, h3] cycles
    cycles = [p.cycle for p in phases]
    assert cycles[2] == cycles[3] != cycles[4] == cycles[5]
    full = [cycles[i : i + 3] for i in range(7, 19, 3)]
    assert all(len(set(c)) == 1 for c in full) and len({c[0] for c in full}) == 4
    assert cycles[6] not in {c[0] for c in full}
    # "cycle_start" = the model before the cycle's primitive retraining: the h2 phase's cycle starts right before it
    for i, p in enumerate(phases):
        if p.old_model == CS:
            assert phases[i - 1].level == 1 and [q.cycle for q in phases].index(p.cycle) == i - 1


def test_build_schedule_four_levels():
    phases = build_schedule(4)
    assert as_schedule(phases, 4) == phases
    assert len(phases) == 6 + (1 + 4 * 3) + (1 + 4 * 4)
    assert build_schedule(3) == phases[:19]
    tail = phases[-17:]
    assert row(tail[0]) == (4, 4, 3, None, False, PS, False)  # level 4 is introduced from reset
    for i in range(4):
        cycle = tail[1 + 4 * i : 5 + 4 * i]
        assert [p.level for p in cycle] == [1, 2, 3, 4]
        assert [p.bootstrap for p in cycle] == [4, 4, 4, None]
        assert [p.consolidate for p in cycle] == [False, True, True, True]
        assert [p.old_model for p in cycle] == [PS, CS, CS, PS]
        assert len({p.cycle for p in cycle}) == 1
    assert phases[-1].level == 4
    for i, p in enumerate(phases):  # every bootstrap level was trained before the phase
        assert p.bootstrap is None or p.bootstrap in {q.level for q in phases[:i]}
    assert build_schedule(1) == [Phase(1, 7, 5)]


def test_schedule_config_shapes_the_default_schedule_and_checks_its_knobs():
    assert resolve_schedule(ScheduleConfig(), 3) == build_schedule(3) == resolve_schedule("default", 3)
    assert resolve_schedule({"name": "default", "n_cycles": 1}, 3) == build_schedule(3, n_cycles=1)
    assert len(build_schedule(3, n_cycles=1)) == 19 - 3 * 3
    assert resolve_schedule(ScheduleConfig("quick"), 2) == quick_schedule(2)
    with pytest.raises(ValueError, match="shapes the 'default' schedule only, not 'quick'"):
        ScheduleConfig("quick", n_cycles=1)
    with pytest.raises(ValueError, match="n_level2_cycles must be None or an integer >= 0"):
        ScheduleConfig(n_level2_cycles=-1)
    with pytest.raises(ValueError, match="unknown schedule 'fast'"):
        ScheduleConfig("fast")
    with pytest.raises(ValueError, match=r"ScheduleConfig has no field\(s\) \['cycles'\]"):
        resolve_schedule({"cycles": 2}, 3)


def test_quick_schedule_trains_every_level_once():
    phases = quick_schedule(3)
    assert [(p.level, p.bootstrap) for p in phases] == [(1, None), (2, None), (1, 2), (3, None), (1, 3)]
    assert all(p.iterations == 1 and p.initial_epochs == 1 for p in phases)
    assert as_schedule(phases, 3) == phases


@pytest.mark.parametrize(
    ("schedule", "error", "match"),
    [
        ([], ValueError, "the schedule is empty"),
        (
            [{"level": 1, "iterations": 1, "annealed_iterations": 0, "epochs": 3}],
            ValueError,
            r"schedule phase 0: unknown fields \['epochs'\]",
        ),
        ([{"level": 1}], ValueError, r"schedule phase 0: .*iterations"),
        ([Phase(1, 1, 0), Phase(4, 1, 0)], ValueError, r"schedule phase 1: level must be in \[1, 3\], got 4"),
        ([Phase(1, 2, 3)], ValueError, r"annealed_iterations must be in \[0, iterations=2\], got 3"),
        ([Phase(1, 0, 0)], ValueError, "iterations must be a positive integer"),
        (
            [Phase(1, 1, 0), Phase(2, 1, 0), Phase(1, 1, 0, bootstrap=3)],
            ValueError,
            "schedule phase 2 bootstraps on level 3, which is not trained before it",
        ),
        ([Phase(1, 1, 0), Phase(2, 1, 0, bootstrap=2)], ValueError, "bootstrap must be None or a level above 2"),
        (
            [Phase(1, 1, 0), Phase(3, 1, 0)],
            ValueError,
            r"schedule phase 1 trains level 3 before level\(s\) \[2\] were ever trained",
        ),
        ([Phase(2, 1, 0)], ValueError, r"trains level 2 before level\(s\) \[1\]"),
        ([Phase(1, 1, 0, old_model="last")], ValueError, "old_model must be 'phase_start' or 'cycle_start'"),
        ("quick", TypeError, "resolve schedule names first"),
        ([(1, 1, 0)], TypeError, "schedule phase 0 must be a Phase or a dict, got tuple"),
    ],
)
def test_as_schedule_rejects(schedule, error, match):
    with pytest.raises(error, match=match):
        as_schedule(schedule, 3)


def test_as_schedule_accepts_dicts():
    phases = as_schedule([{"level": 1, "iterations": 2, "annealed_iterations": 1}, Phase(2, 1, 0)], 2)
    assert phases == [Phase(1, 2, 1), Phase(2, 1, 0)]


# --------------------------------------------------------------------------------------------
# helpers for engine runs

FAST = {"grid_points_per_dim": 4, "primitive_random_sequences": 16, "bootstrap_buffer": 100}
#: the rich schedule's epoch settings differ per kind of training call, so records show which one ran
RICH_SETTINGS = {**FAST, "logistic_epochs_primitive": 3, "bootstrap_initial_epochs": 2, "logistic_epochs_level": 3}
E = {"initial_epochs": 1, "const_epochs": 2}

#: primitive (annealed, repulsion); h2 (random first, then annealed with repulsion, then const); h3;
#: primitive bootstrapped on h3 (annealed: repulsion + edge flips); h2 bootstrapped on h3 (warm-up
#: variants, cycle-start old model, consolidate, annealed second iteration); h3 consolidate.
RICH = [
    Phase(1, 2, 1, **E),
    Phase(2, 3, 2, **E),
    Phase(3, 1, 0, **E),
    Phase(1, 2, 1, bootstrap=3, cycle=0, **E),
    Phase(2, 2, 2, bootstrap=3, consolidate=True, old_model="cycle_start", cycle=0, **E),
    Phase(3, 2, 2, consolidate=True, cycle=0, **E),
]
RICH_ITERATIONS = [(i, c) for i, p in enumerate(RICH) for c in range(p.iterations)]


def make_trainer(schedule, seed=0, init_seed=0, n_levels=3, **settings) -> HLSLTrainer:
    torch.manual_seed(init_seed)
    hierarchy = SkillHierarchy(4, 2, (1, 2, 3), HierarchyConfig(n_levels=n_levels))
    s = TrainSettings(**{**FAST, **settings})
    return HLSLTrainer(hierarchy, gym.make("CartPole-mod"), as_schedule(schedule, n_levels), s, seed=seed)


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def changed_levels(before: dict[str, torch.Tensor], after: dict[str, torch.Tensor]) -> set[int]:
    """Levels (1-based) with at least one tensor that differs ("levels.<i>." prefixes of the hierarchy)."""
    assert before.keys() == after.keys()
    return {int(k.split(".")[1]) + 1 for k in before if not torch.equal(before[k], after[k])}


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"tensors differ: {different[:5]}"


@dataclass
class Recorder(TrainerHooks):
    """Keeps everything the hooks are told; optionally asks to stop after ``stop_after`` iterations."""

    stop_after: int | None = None
    env_steps: list[int] = field(default_factory=list)
    gradient_levels: list[int] = field(default_factory=list)
    gradient_scalars: list[dict[str, float]] = field(default_factory=list)
    records: list[IterationRecord] = field(default_factory=list)
    grads_per_record: list[int] = field(default_factory=list)
    steps_per_record: list[int] = field(default_factory=list)
    before_iteration: list[dict[str, torch.Tensor]] = field(default_factory=list)

    def on_env_steps(self, total_env_steps: int) -> None:
        self.env_steps.append(total_env_steps)

    def on_gradient_step(self, level: int, scalars: dict[str, float]) -> None:
        self.gradient_levels.append(level)
        self.gradient_scalars.append(dict(scalars))

    def on_iteration_end(self, record: IterationRecord) -> None:
        self.records.append(record)
        self.grads_per_record.append(len(self.gradient_levels))
        self.steps_per_record.append(self.env_steps[-1])

    def stop_requested(self) -> bool:
        return self.stop_after is not None and len(self.records) >= self.stop_after


def run_with_snapshots(trainer: HLSLTrainer, hooks: Recorder, after=None) -> list[dict[str, torch.Tensor]]:
    """Run to the end one iteration at a time; the weights before each iteration and at the end."""
    snaps = []
    while not trainer.done:
        snaps.append(snapshot(trainer.hierarchy))
        trainer.run_iteration(hooks)
        if after is not None:
            after()
    snaps.append(snapshot(trainer.hierarchy))
    return snaps


def saved_state(trainer: HLSLTrainer) -> bytes:
    """Trainer state + hierarchy weights, serialised as they will be stored (torch.save)."""
    buffer = io.BytesIO()
    torch.save({"trainer": trainer.state_dict(), "hierarchy": trainer.hierarchy.state_dict()}, buffer)
    return buffer.getvalue()


def load_saved(data: bytes) -> dict:
    return torch.load(io.BytesIO(data), weights_only=True)


class CountingEnv:
    """Delegates to a batch env and counts the env transitions really taken (active, not-ended copies)."""

    def __init__(self, env, counter: list[int]) -> None:
        self._inner = env
        self._counter = counter

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def step(self, actions, mask=None):
        ended = self._inner.ended
        active = ~ended if mask is None else np.asarray(mask, dtype=bool) & ~ended
        self._counter[0] += int(active.sum())
        return self._inner.step(actions, mask)


# --------------------------------------------------------------------------------------------
# a tiny 3-level run


@pytest.mark.slow
def test_quick_three_level_run_hooks_and_frozen_levels():
    trainer = make_trainer(quick_schedule(3))
    hooks = Recorder()
    snaps = run_with_snapshots(trainer, hooks)
    assert trainer.done and trainer.run(hooks)  # run() on a finished schedule returns True at once
    with pytest.raises(RuntimeError, match="already run to its end"):
        trainer.run_iteration()

    records = hooks.records
    assert [r.phase.level for r in records] == [1, 2, 1, 3, 1]
    assert [r.phase_index for r in records] == [0, 1, 2, 3, 4]
    assert all(r.phase_done for r in records) and [r.schedule_done for r in records] == [False] * 4 + [True]
    # env steps: a strictly growing running total that ends at the trainer's count
    assert hooks.env_steps[0] > 0 and np.all(np.diff(hooks.env_steps) > 0)
    assert hooks.env_steps[-1] == trainer.env_steps == records[-1].env_steps
    assert [r.env_steps for r in records] == hooks.steps_per_record
    # gradient steps: one hook call per step, tagged with the level of the iteration that took it
    assert len(hooks.gradient_levels) == trainer.gradient_steps == sum(r.train.gradient_steps for r in records)
    assert [r.gradient_steps for r in records] == hooks.grads_per_record
    bounds = [0, *hooks.grads_per_record]
    for r, lo, hi in zip(records, bounds[:-1], bounds[1:]):
        assert hi > lo and set(hooks.gradient_levels[lo:hi]) == {r.phase.level}
    for scalars in hooks.gradient_scalars:
        assert {"loss", "reconstruction", "kl", "elbo", "beta", "grad_norm"} <= scalars.keys()
        assert all(math.isfinite(v) for v in scalars.values())
        assert 0.0 < scalars["beta"] <= 1.0
    for r in records:
        level, horizon = r.phase.level, trainer.hierarchy.horizon(r.phase.level)
        assert math.isfinite(r.train.loss) and math.isfinite(r.train.kl) and r.train.gradient_steps > 0
        assert all(math.isfinite(v) for v in r.scalars().values())
        assert r.metrics.level == level and r.metrics.horizon == horizon and r.metrics.n_skills == 16
        assert r.grid_mu.shape == r.grid_logvar.shape == (16, 2) and np.isfinite(r.grid_mu).all()
        assert r.grid_lengths.shape == (16,) and r.grid_lengths.min() >= 1 and r.grid_lengths.max() <= horizon
    # only the trained level's parameters change in an iteration (level 3 leaves the shared g2 bottom alone)
    for r, before, after in zip(records, snaps[:-1], snaps[1:]):
        assert changed_levels(before, after) == {r.phase.level}


# --------------------------------------------------------------------------------------------
# the rich schedule, with the sampler calls recorded


@pytest.fixture(scope="module")
def rich_run():
    """RICH run once (seed 0) with every sampler call of the engine and every env step recorded.

    The saved state (as bytes) after every iteration is kept for the resume tests.
    """
    trainer = make_trainer(RICH, **RICH_SETTINGS)
    calls: list[tuple] = []
    counter = [0]

    def where():
        return trainer.phase_index, trainer.iteration

    def wrap(name, real, describe):
        def wrapper(*args, **kwargs):
            calls.append((*where(), name, *describe(*args, **kwargs)))
            return real(*args, **kwargs)

        return wrapper

    def level_sets(ctx, level, skills, variants, n_rep, *args, replace_prob=0.0, **kwargs):
        return ctx.hierarchy is trainer.hierarchy, level, len(skills), tuple(variants), n_rep, replace_prob, ctx.old

    def boot(ctx, skills, n_sets, level, *args, **kwargs):
        return ctx.hierarchy is trainer.hierarchy, level, len(skills), n_sets, ctx.old

    def nonboot(ctx, skills, pool, n_sets, *args, **kwargs):
        return ctx.hierarchy is trainer.hierarchy, len(skills), n_sets

    def repulsion(batch, n_actions, rng, n_edges=None, edge_cap=10):
        return len(batch), n_edges is not None, edge_cap

    def random_pairs(ctx, n_sequences, n_pairs, held=False):
        return n_sequences, n_pairs, held

    real_env = trainer._env
    trainer._env = lambda n: CountingEnv(real_env(n), counter)
    hooks = Recorder()
    with pytest.MonkeyPatch.context() as mp:
        for name, describe in [
            ("sample_level_sets", level_sets),
            ("bootstrap_pairs", boot),
            ("nonbootstrap_pairs", nonboot),
            ("apply_repulsion_labels", repulsion),
            ("random_action_pairs", random_pairs),
        ]:
            mp.setattr(trainer_mod, name, wrap(name, getattr(trainer_mod, name), describe))
        states: dict[int, bytes] = {}
        snaps = run_with_snapshots(trainer, hooks, lambda: states.setdefault(len(hooks.records), saved_state(trainer)))
    return SimpleNamespace(trainer=trainer, hooks=hooks, calls=calls, counted=counter[0], snaps=snaps, states=states)


@pytest.mark.slow  # the rich_run fixture trains the whole RICH schedule
def test_rich_run_sampler_wiring(rich_run):
    """Which sampler ran in which iteration, with which sets, variants and old model.

    docs/algorithm.md, sections 3.2 and 4.
    """
    trainer, calls = rich_run.trainer, rich_run.calls
    n_sel = {(r.phase_index, r.iteration): r.n_selected for r in rich_run.hooks.records}
    R, W2 = FROM_RESET, StartVariant(2, None)
    W3x3, W3x4, W3x7 = StartVariant(3, 3), StartVariant(3, 4), StartVariant(3, 7)
    expected = [
        # primitive: random-action data, then skill scoring on the grid and the four sets of the annealed iteration
        (0, 0, "random_action_pairs", 16, 20, False),  # CartPole-mod: fresh draws (Discrete)
        (0, 0, "nonbootstrap_pairs", True, 16, 1),
        (0, 0, "nonbootstrap_pairs", True, n_sel[0, 0], 4),
        (0, 0, "apply_repulsion_labels", 4 * n_sel[0, 0], False, 10),
        # (0, 1): the last iteration only trains: its data would never be used (fix g)
        # h2: random sub-skills over the whole grid; then selected skills (scored on the diagnostics
        # rollouts, so no sampling call) with 3 repulsion sets while annealing, none after
        (1, 0, "sample_level_sets", True, 2, 16, (R,), 0, 1.0),
        (1, 1, "sample_level_sets", True, 2, n_sel[1, 1], (R,), 3, 0.0),
        (1, 2, "sample_level_sets", True, 2, n_sel[1, 2], (R,), 0, 0.0),
        (2, 0, "sample_level_sets", True, 3, 16, (R,), 0, 1.0),
        # primitive bootstrapped on h3: initial data on the grid, scoring, four sets with edge flips (capped)
        (3, 0, "bootstrap_pairs", True, 3, 16, 1),
        (3, 0, "bootstrap_pairs", True, 3, 16, 1),
        (3, 0, "bootstrap_pairs", True, 3, n_sel[3, 0], 4),
        (3, 0, "apply_repulsion_labels", 4 * n_sel[3, 0], True, 10),
        # h2 bootstrapped on h3: scoring after a 3-top-step h3 warm-up, then the four start variants
        (4, 0, "sample_level_sets", True, 2, 16, (W3x3,), 0, 0.0),
        (4, 0, "sample_level_sets", True, 2, n_sel[4, 0], (R, W2, W3x4, W3x7), 0, 0.0),
        (4, 1, "sample_level_sets", True, 2, 16, (W3x3,), 0, 0.0),
        (4, 1, "sample_level_sets", True, 2, n_sel[4, 1], (R, W2, W3x4, W3x7), 3, 0.0),
        (5, 0, "sample_level_sets", True, 3, 16, (R,), 0, 1.0),
        (5, 1, "sample_level_sets", True, 3, n_sel[5, 1], (R,), 3, 0.0),
    ]

    def strip(call):
        return call[:-1] if call[2] in ("sample_level_sets", "bootstrap_pairs") else call

    assert [strip(c) for c in calls] == expected
    # old models: phase-start copy for the bootstrapped primitive; for the h2 phase the model at the START
    # of the cycle (before the primitive was retrained), one object for the whole phase
    before = dict(zip(RICH_ITERATIONS, rich_run.snaps))
    boot_old = {id(c[-1]) for c in calls if c[2] == "bootstrap_pairs"}
    assert len(boot_old) == 1
    olds = [c[-1] for c in calls if c[:3] in ((4, 0, "sample_level_sets"), (4, 1, "sample_level_sets"))]
    assert len({id(o) for o in olds}) == 1 and olds[0] is not trainer.hierarchy
    assert_same_weights(snapshot(olds[0]), before[3, 0])
    assert 1 in changed_levels(before[3, 0], before[4, 0])  # ... and the primitive did change in between
    assert_same_weights(snapshot(next(c[-1] for c in calls if c[2] == "bootstrap_pairs")), before[3, 0])


@pytest.mark.slow
def test_rich_run_records(rich_run):
    records = rich_run.hooks.records
    assert [(r.phase_index, r.iteration) for r in records] == RICH_ITERATIONS
    assert [r.beta_mode for r in records] == [
        "logistic",
        "logistic",  # primitive: both calls annealed (the second trains on the 4 sets)
        "logistic",
        "logistic",
        "const",  # h2: first call, annealed, const
        "logistic",  # h3: first call
        "logistic",
        "logistic",  # bootstrapped primitive
        "const",
        "const",  # consolidate
        "const",
        "const",  # consolidate
    ]
    assert [r.epochs for r in records] == [1, 3, 1, 3, 2, 1, 2, 3, 1, 3, 1, 3]
    for r in records:
        n = r.kept["pairs"] if r.phase.level == 1 else r.kept["argmax"] + r.kept["repulsion"]
        assert r.train.gradient_steps == r.epochs * math.ceil(n / 8)
        assert math.isfinite(r.train.loss)
    pairs = [r.kept.get("pairs") for r in records]
    assert pairs[0] == 16 and pairs[1] == 4 * records[0].n_selected  # random data, then argmax + 3 repulsion sets
    assert pairs[6] == 16 and pairs[7] == 4 * records[6].n_selected  # bootstrapped grid data, then the 4 sets
    repulsion = [r.kept.get("repulsion") for r in records]
    annealed = {3, 9, 11}  # the level >= 2 iterations with 0 < c < L
    for i, r in enumerate(records):
        if r.phase.level > 1:
            assert (repulsion[i] > 0) == (i in annealed), (i, r.kept)
    assert records[-1].schedule_done
    for r, before, after in zip(records, rich_run.snaps[:-1], rich_run.snaps[1:]):
        assert changed_levels(before, after) == {r.phase.level}


@pytest.mark.slow
def test_rich_run_env_step_accounting(rich_run):
    """trainer.env_steps equals the env transitions really taken, counted at the batch envs."""
    trainer, hooks = rich_run.trainer, rich_run.hooks
    assert rich_run.counted == trainer.env_steps == hooks.env_steps[-1] > 0
    assert np.all(np.diff(hooks.env_steps) > 0)


def test_env_steps_of_a_single_iteration():
    """One h2 iteration from reset (first iteration: random sub-skills over the grid, then the diagnostics)."""
    trainer = make_trainer([Phase(1, 1, 0, **E), Phase(2, 1, 0, **E)])
    trainer.run_iteration()
    counter = [0]
    real_env = trainer._env
    trainer._env = lambda n: CountingEnv(real_env(n), counter)
    rollouts = []
    real_sample = trainer_mod.sample_level_sets

    def sample(*args, **kwargs):
        batch, steps = real_sample(*args, **kwargs)
        rollouts.append(batch)
        return batch, steps

    start = trainer.env_steps
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trainer_mod, "sample_level_sets", sample)
        record = trainer.run_iteration()
    # the training rollout of the 16 grid skills plus the 16 diagnostics rollouts, nothing else
    assert len(rollouts) == 1 and len(rollouts[0]) == 16
    diag = int(record.grid_lengths.sum())
    assert trainer.env_steps - start == rollouts[0].n_steps + diag == counter[0]


# --------------------------------------------------------------------------------------------
# more levels, seeding, resuming, non-finite losses


def test_four_level_run():
    schedule = [Phase(level, 1, 0, **E) for level in (1, 2, 3, 4)] + [
        Phase(1, 1, 0, bootstrap=4, **E),
        Phase(2, 1, 0, bootstrap=4, **E),
        Phase(3, 1, 0, bootstrap=4, **E),
    ]
    trainer = make_trainer(schedule, n_levels=4, grid_points_per_dim=2)
    assert trainer.hierarchy.horizon(4) == 7**3 * 10 == 3430
    hooks = Recorder()
    snaps = run_with_snapshots(trainer, hooks)
    assert trainer.done
    assert [r.phase.level for r in hooks.records] == [1, 2, 3, 4, 1, 2, 3]
    for r, before, after in zip(hooks.records, snaps[:-1], snaps[1:]):
        assert r.metrics.horizon == trainer.hierarchy.horizon(r.phase.level) and r.n_selected <= 4
        assert r.grid_lengths.shape == (4,) and r.grid_lengths.max() <= r.metrics.horizon
        assert math.isfinite(r.train.loss)
        assert changed_levels(before, after) == {r.phase.level}


def final_run(seed: int, init_seed: int = 0) -> HLSLTrainer:
    trainer = make_trainer(quick_schedule(3), seed=seed, init_seed=init_seed)
    assert trainer.run()
    return trainer


@pytest.mark.slow  # three quick runs
def test_same_seed_same_weights_other_seed_other_weights():
    a, b, c = final_run(0), final_run(0), final_run(1)
    assert_same_weights(snapshot(a.hierarchy), snapshot(b.hierarchy))
    assert a.env_steps == b.env_steps and a.gradient_steps == b.gradient_steps
    # same initial weights, other trainer seed: the run differs
    assert changed_levels(snapshot(a.hierarchy), snapshot(c.hierarchy)) == {1, 2, 3}


@pytest.mark.parametrize(
    "stop_after",
    [
        pytest.param(1, id="mid-primitive-pending-data"),
        pytest.param(3, id="mid-h2-from-reset"),
        pytest.param(5, id="between-phases"),
        pytest.param(7, id="mid-bootstrapped-primitive"),
        pytest.param(9, id="mid-bootstrapped-h2-cycle-model"),
        pytest.param(11, id="mid-h3-from-reset"),
    ],
)
@pytest.mark.slow
def test_resume_is_exact(rich_run, stop_after):
    """Resume from the state saved after ``stop_after`` iterations; finish; compare with the uninterrupted run."""
    reference, ref_hooks = rich_run.trainer, rich_run.hooks
    state = load_saved(rich_run.states[stop_after])
    # a fresh trainer with other initial weights and another seed: everything must come from the state
    second = make_trainer(RICH, seed=123, init_seed=7, **RICH_SETTINGS)
    second.hierarchy.load_state_dict(state["hierarchy"])
    second.load_state_dict(state["trainer"])
    assert (second.phase_index, second.iteration) == RICH_ITERATIONS[stop_after]
    hooks = Recorder()
    assert second.run(hooks)
    assert [r.train.loss for r in hooks.records] == [r.train.loss for r in ref_hooks.records[stop_after:]]
    assert second.env_steps == reference.env_steps
    assert second.gradient_steps == reference.gradient_steps
    assert_same_weights(snapshot(second.hierarchy), snapshot(reference.hierarchy))


@pytest.mark.slow
def test_stop_and_save_to_file(rich_run, tmp_path):
    """A hook-requested stop gives the same state as the uninterrupted run had there; it loads weights-only."""
    trainer = make_trainer(RICH, **RICH_SETTINGS)
    assert not trainer.run(Recorder(stop_after=9))  # inside the bootstrapped h2 phase
    state = trainer.state_dict()
    assert state["phase"] is not None and state["phase"]["old_is_cycle_model"]
    assert state["cycle_model"] is not None and state["phase"]["pending"] is None
    torch.save({"trainer": state, "hierarchy": trainer.hierarchy.state_dict()}, tmp_path / "state.pt")
    loaded = torch.load(tmp_path / "state.pt", weights_only=True)
    expected = load_saved(rich_run.states[9])
    assert_same_weights(loaded["hierarchy"], expected["hierarchy"])
    got, want = loaded["trainer"], expected["trainer"]
    assert got.keys() == want.keys()
    for key in ("phase_index", "iteration", "env_steps", "gradient_steps", "numpy_rng", "cycle_of_model"):
        assert got[key] == want[key], key
    assert torch.equal(got["torch_rng"], want["torch_rng"])
    assert_same_weights(got["cycle_model"], want["cycle_model"])
    assert_same_weights(got["phase"]["old_model"], want["phase"]["old_model"])
    # mid-primitive: the pending data (next training set) is part of the state
    pending = load_saved(rich_run.states[1])["trainer"]["phase"]["pending"]
    assert pending["observations"].shape == (pending["source"].numel(), 20, 4)
    assert sorted(set(pending["source"].tolist())) == [0, 1, 2, 3]  # the argmax and three repulsion sets


def nan_batch(level: int, hierarchy: SkillHierarchy, bad_rows: list[int]) -> TrajectoryBatch:
    gen = torch.Generator().manual_seed(0)
    t = 20 if level == 1 else hierarchy.horizon(level)
    obs = 0.1 * torch.randn(16, t, 4, generator=gen)
    obs[bad_rows, 3, 2] = float("nan")  # theta: a dimension the networks see
    actions = torch.randint(0, 2, (16, t), generator=gen)
    lengths = torch.full((16,), t) if level == 1 else torch.randint(10, t, (16,), generator=gen)
    return TrajectoryBatch(obs, actions, torch.full((16, t, 2), 0.5), lengths, level)


# the library formats the loss with float() on a tensor that requires grad (harmless UserWarning)
_PAPER = TrainSettings()


@pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad")
@pytest.mark.parametrize("level", [1, 2])
def test_train_vae_non_finite_loss_keeps_parameters(level):
    torch.manual_seed(0)
    hierarchy = SkillHierarchy(4, 2, (1, 2, 3), HierarchyConfig(n_levels=2))
    before = snapshot(hierarchy)
    optimizer = make_optimizer(hierarchy, level, 5e-3)
    steps = []
    with pytest.raises(NonFiniteLossError, match=f"level-{level} loss became nan"):
        train_vae(
            hierarchy,
            level,
            nan_batch(level, hierarchy, list(range(16))),
            2,
            "const",
            optimizer,
            torch.Generator().manual_seed(0),
            _PAPER,
            LossShaping(),
            on_step=steps.append,
        )
    assert steps == [] and not optimizer.state  # no step was taken
    assert_same_weights(snapshot(hierarchy), before)
    # one bad row among good ones: the steps before it are kept, the parameters stay finite
    clean = copy.deepcopy(hierarchy)
    with pytest.raises(NonFiniteLossError):
        train_vae(
            hierarchy,
            level,
            nan_batch(level, hierarchy, [5]),
            2,
            "const",
            optimizer,
            torch.Generator().manual_seed(0),
            _PAPER,
            LossShaping(),
        )
    assert all(torch.isfinite(p).all() for p in hierarchy.parameters())
    assert changed_levels(snapshot(clean), snapshot(hierarchy)) <= {level}


def test_adam_step_gives_torch_adams_bits_and_state():
    """``AdamStep`` (lists gathered once, one add for the step counters) updates exactly as ``Adam.step``."""
    from sb3_hlsl.training.vae import AdamStep

    def run(fast: bool):
        torch.manual_seed(0)
        hierarchy = SkillHierarchy(4, 2, (1, 2))
        optimizer = make_optimizer(hierarchy, 2, 5e-3)
        params = optimizer.param_groups[0]["params"]
        gen = torch.Generator().manual_seed(1)
        stepper = AdamStep(optimizer)
        for i in range(6):
            for k, p in enumerate(params):
                # step 3 leaves one parameter without a gradient: torch skips it, and so must AdamStep
                p.grad = None if (i == 3 and k == 0) else torch.randn(p.shape, generator=gen)
            stepper.step() if fast else optimizer.step()
            if i == 4:  # a state_dict round trip mid-way (a resumed run) keeps working
                buffer = io.BytesIO()
                torch.save(optimizer.state_dict(), buffer)
                buffer.seek(0)
                optimizer.load_state_dict(torch.load(buffer, weights_only=True))
                stepper = AdamStep(optimizer)
        if fast:
            assert stepper._fast and stepper._ready  # the fused fast path ran, not torch's fallback
        return [p.detach().clone() for p in params], optimizer.state_dict()["state"]

    (torch_params, torch_state), (fast_params, fast_state) = run(False), run(True)
    assert all(torch.equal(a, b) for a, b in zip(torch_params, fast_params, strict=True))
    assert torch_state.keys() == fast_state.keys()
    for key in torch_state:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(torch_state[key][name], fast_state[key][name]), (key, name)
    assert float(torch_state[0]["step"]) == 5.0 and float(torch_state[1]["step"]) == 6.0  # the skipped one is behind



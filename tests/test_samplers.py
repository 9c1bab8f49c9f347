"""The samplers of docs/algorithm.md, section 3.2, on CartPole-mod with small (untrained) hierarchies.

Every test checks what the sampler produced against those docs, mostly by replaying or recording
the rollouts it ran: the primitive pair samplers (non-bootstrap and bootstrap), the repulsion
labels and the level >= 2 trajectory sets with their start variants.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

import sb3_hlsl.sampling.level_sets as level_sets_mod
import sb3_hlsl.sampling.primitive as primitive_mod
from sb3_hlsl.envs import BatchCartPoleMod
from sb3_hlsl.extensions import WarmStart
from sb3_hlsl.model import HierarchyConfig, SkillHierarchy
from sb3_hlsl.sampling.context import SamplingContext
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.level_sets import FROM_RESET, StartVariant, sample_level_sets
from sb3_hlsl.sampling.primitive import (
    PRIMITIVE_SETS,
    apply_repulsion_labels,
    bootstrap_pairs,
    nonbootstrap_pairs,
)
from sb3_hlsl.sampling.repulsion import REPULSION_RANKS, confidence_band_mask
from sb3_hlsl.sampling.rollout import rollout, warm_up_in_place
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.settings import TrainSettings

PAPER = TrainSettings()
#: the non-bootstrap sampler's (rounds, block): the paper's 20 rounds of 5 + 5 steps
ROUNDS = (PAPER.primitive_rounds, PAPER.primitive_block)

torch.set_num_threads(1)

RESET_BOUND = 0.05  # CartPole-mod resets every state component uniformly in [-0.05, 0.05]


def make_hierarchy(seed: int, n_levels: int = 3) -> SkillHierarchy:
    torch.manual_seed(seed)
    return SkillHierarchy(4, 2, (1, 2, 3), HierarchyConfig(n_levels=n_levels)).eval()


@pytest.fixture(scope="module")
def models() -> tuple[SkillHierarchy, SkillHierarchy]:
    """(new, old): two differently initialised 3-level hierarchies."""
    return make_hierarchy(0), make_hierarchy(1)


@pytest.fixture(scope="module")
def grid() -> torch.Tensor:
    return torch.from_numpy(latent_grid(4, 2))  # 16 codes


def context(hierarchy, env_factory, rng, generator=None, **fields) -> SamplingContext:
    """The samplers' context: the model, env copies and random streams of one test."""
    return SamplingContext(hierarchy, env_factory, rng, generator or torch.Generator().manual_seed(0), **fields)


def env_factory(first_seed: int = 100):
    """A batch-env factory that seeds every env it makes differently (and reproducibly)."""
    seeds = itertools.count(first_seed)
    return lambda n: BatchCartPoleMod(n, seed=next(seeds))


def greedy_labels(hierarchy: SkillHierarchy, obs: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(argmax action, action probabilities) of the primitive under per-row codes ``z`` at every pair."""
    with torch.no_grad():
        logits = hierarchy.primitive_logits(obs, z.unsqueeze(1).expand(-1, obs.shape[1], -1))
    return logits.argmax(-1), torch.softmax(logits, dim=-1)


# --------------------------------------------------------------------------------------------
# non-bootstrap sampler


@pytest.mark.parametrize("n_sets", [1, 4])
def test_nonbootstrap_pairs_layout_and_labels(models, grid, n_sets):
    hierarchy, _ = models
    skills = grid[:6]
    n = len(skills)
    ctx = context(hierarchy, env_factory(), np.random.default_rng(0))
    batch, steps = nonbootstrap_pairs(ctx, skills, grid, n_sets, *ROUNDS)
    b = n_sets * n
    assert batch.observations.shape == (b, 20, 4)
    assert batch.actions.shape == (b, 20) and batch.probs.shape == (b, 20, 2)
    assert batch.level == 1 and batch.lengths.tolist() == [20] * b
    assert steps == b * 200  # 20 rounds x (5 own + 5 filler steps), reset mode
    # set-major: rows s*N .. s*N+N-1 are set s, each holding every skill once in order
    torch.testing.assert_close(batch.source, torch.arange(n_sets).repeat_interleave(n))
    torch.testing.assert_close(batch.skills, skills.repeat(n_sets, 1))
    # label = the primitive's greedy action under the row's own skill, at the recorded state
    labels, probs = greedy_labels(hierarchy, batch.observations, batch.skills)
    torch.testing.assert_close(batch.actions, labels)
    torch.testing.assert_close(batch.probs, probs)
    # the pair-0 states are reset states; later pairs lie on full trajectories (not zero padding)
    assert batch.observations[:, 0].abs().max() <= RESET_BOUND
    assert (batch.observations.abs().sum(-1) > 0).all()


def test_nonbootstrap_pairs_replay_matches_spec(models, grid):
    """Replay the non-bootstrap sampler (docs/algorithm.md, section 3.2) step by step.

    20 rounds of [5 steps z*, 5 steps filler], reset on a fall. A single-code filler pool makes the
    fillers known; the env seeds are the same, so the kept states (positions 0, 10, ..., 190) must
    agree exactly.
    """
    hierarchy, _ = models
    skills, filler = grid[[0, 5, 10, 15]], grid[[6]]
    n_sets = 2
    ctx = context(hierarchy, lambda n: BatchCartPoleMod(n, seed=7), np.random.default_rng(3))
    batch, _ = nonbootstrap_pairs(ctx, skills, filler, n_sets, *ROUNDS)
    z = skills.repeat(n_sets, 1)
    b = len(z)
    env = BatchCartPoleMod(b, seed=7)
    obs = env.reset()
    kept, falls = [], 0
    with torch.no_grad():
        for _round in range(20):
            for code in (z, filler.expand(b, -1)):
                for t in range(5):
                    o = torch.from_numpy(obs)
                    if code is z and t == 0:
                        kept.append(o)
                    action = torch.softmax(hierarchy.primitive_logits(o, code), -1).argmax(-1)
                    obs, terminated = env.step(action.numpy())
                    if terminated.any():
                        falls += int(terminated.sum())
                        obs = env.reset(terminated)
    assert falls > 0  # the replay exercised reset-and-continue
    torch.testing.assert_close(batch.observations, torch.stack(kept, dim=1), rtol=0, atol=0)


# --------------------------------------------------------------------------------------------
# bootstrap sampler


class RolloutRecorder:
    """Wraps ``rollout`` and keeps (model, level, batch, active) of every call."""

    def __init__(self, real):
        self.real = real
        self.calls: list[tuple[SkillHierarchy, int, TrajectoryBatch, np.ndarray | None]] = []

    def __call__(self, hierarchy, level, skills, env, **kwargs):
        batch, codes = self.real(hierarchy, level, skills, env, **kwargs)
        active = kwargs.get("active")
        self.calls.append((hierarchy, level, batch, None if active is None else np.asarray(active).copy()))
        return batch, codes


def rebuild_buffers(calls, buffer_len: int) -> dict[int, tuple[torch.Tensor, list[list[int]]]]:
    """Per rollout level: the buffers the recorded old-model runs fill, and the falls (ends < buffer_len)."""
    out: dict[int, tuple[torch.Tensor, list[list[int]]]] = {}
    for level, group in itertools.groupby(calls, key=lambda c: c[1]):
        group = list(group)
        k = len(group[0][2])
        buffers = torch.zeros(k, buffer_len, 4)
        filled = np.zeros(k, dtype=np.int64)
        ends: list[list[int]] = [[] for _ in range(k)]
        for _, _, batch, active in group:
            for i in np.flatnonzero(active):
                length = int(batch.lengths[i])
                take = min(length, buffer_len - filled[i])
                buffers[i, filled[i] : filled[i] + take] = batch.observations[i, :take]
                if bool(batch.terminated[i]) and filled[i] + length < buffer_len:
                    ends[i].append(int(filled[i] + length))
                filled[i] += length
        assert (filled >= buffer_len).all()  # every buffer was filled before the sampler stopped
        assert level not in out  # one batched group of runs per level
        out[int(level)] = (buffers, ends)
    return out


def rows_containing(buffers: torch.Tensor, pairs: torch.Tensor) -> list[int]:
    """Indices of the buffers that contain every one of the (20, obs_dim) ``pairs`` states."""
    hits = (buffers[:, :, None, :] == pairs[None, None]).all(-1).any(1).all(-1)  # (k,)
    return torch.nonzero(hits).flatten().tolist()


@pytest.mark.parametrize("random_split", [False, True])
def test_bootstrap_pairs_states_edges_labels_and_split(models, grid, monkeypatch, random_split):
    new, old = models
    skills = grid[:10]
    n, n_sets, buffer_len = len(skills), 3, 60
    recorder = RolloutRecorder(primitive_mod.rollout)
    monkeypatch.setattr(primitive_mod, "rollout", recorder)
    ctx = context(new, env_factory(), np.random.default_rng(5), torch.Generator().manual_seed(5), grid=grid, old=old)
    batch, steps, n_edges = bootstrap_pairs(
        ctx,
        skills,
        n_sets,
        3,
        buffer_len=buffer_len,
        level2_share=0.4,
        random_split=random_split,
    )
    b = n_sets * n
    assert batch.observations.shape == (b, 20, 4) and n_edges.shape == (b,)
    torch.testing.assert_close(batch.source, torch.arange(n_sets).repeat_interleave(n))
    torch.testing.assert_close(batch.skills, skills.repeat(n_sets, 1))
    # only the OLD model ran, at levels 2 and 3, and every env step it took is counted
    assert all(model is old for model, *_ in recorder.calls)
    assert {level for _, level, _, _ in recorder.calls} == {2, 3}
    assert steps == sum(batch_.n_steps for *_, batch_, _ in recorder.calls)
    groups = rebuild_buffers(recorder.calls, buffer_len)
    n_level2 = math.ceil(0.4 * n)
    assert len(groups[2][0]) == n_sets * n_level2 and len(groups[3][0]) == n_sets * (n - n_level2)

    # Which old-model buffer did each row's pairs come from? Exactly one, and it holds all 20 states.
    assert (batch.observations.abs().sum(-1) > 0).all()
    owner: dict[int, tuple[int, int]] = {}
    for row in range(b):
        pairs = batch.observations[row]
        found = [(level, i) for level, (buf, _) in groups.items() for i in rows_containing(buf, pairs)]
        assert len(found) == 1, f"row {row}: pairs found in buffers {found}"
        owner[row] = found[0]
    level2_rows = sorted(row for row, (level, _) in owner.items() if level == 2)
    for level in (2, 3):
        rows = sorted(row for row, (lv, _) in owner.items() if lv == level)
        assert [owner[row][1] for row in rows] == list(range(len(rows)))  # buffers in row order
    per_set = [[row - s * n for row in level2_rows if s * n <= row < (s + 1) * n] for s in range(n_sets)]
    assert all(len(rows) == n_level2 for rows in per_set)  # ceil(0.4 N) level-2 skills in every set
    if random_split:
        assert any(rows != list(range(n_level2)) for rows in per_set)
    else:
        assert all(rows == list(range(n_level2)) for rows in per_set)  # the first 40% of the list

    # edges: 2 per fall before the buffer end; slots 2m, 2m+1 are the states 7 and 1 steps before fall m
    assert (n_edges > 0).all()  # a fresh model drops the pole within ~20 steps
    for row, (level, i) in owner.items():
        buf, ends = groups[level][0][i], groups[level][1][i]
        assert n_edges[row] == 2 * len(ends)
        edges = [p for e in ends for p in (max(e - 7, 0), max(e - 1, 0))][:10]
        torch.testing.assert_close(batch.observations[row, : len(edges)], buf[edges], rtol=0, atol=0)

    # labels and probabilities come from the NEW model under the row's skill (not from the old one)
    labels, probs = greedy_labels(new, batch.observations, batch.skills)
    torch.testing.assert_close(batch.actions, labels)
    torch.testing.assert_close(batch.probs, probs)
    _, old_probs = greedy_labels(old, batch.observations, batch.skills)
    assert not torch.allclose(batch.probs, old_probs, atol=1e-3)


def test_bootstrap_pairs_level2_bootstrap_uses_only_level2(models, grid, monkeypatch):
    new, old = models
    recorder = RolloutRecorder(primitive_mod.rollout)
    monkeypatch.setattr(primitive_mod, "rollout", recorder)
    ctx = context(new, env_factory(), np.random.default_rng(1), torch.Generator().manual_seed(1), grid=grid, old=old)
    batch, _, n_edges = bootstrap_pairs(
        ctx,
        grid[:5],
        2,
        2,
        buffer_len=40,
        level2_share=PAPER.bootstrap_level2_share,
    )
    assert {level for _, level, _, _ in recorder.calls} == {2}
    assert len(recorder.calls[0][2]) == 10 and len(batch) == 10
    groups = rebuild_buffers(recorder.calls, 40)
    assert n_edges.tolist() == [2 * len(e) for e in groups[2][1]]


# --------------------------------------------------------------------------------------------
# repulsion labels


def pair_sets(n_skills: int, n_actions: int, seed: int) -> TrajectoryBatch:
    """Four sets (argmax, high, mid, low) of ``n_skills`` rows of 20 pairs with random policies."""
    gen = torch.Generator().manual_seed(seed)
    b = 4 * n_skills
    probs = torch.softmax(3 * torch.randn(b, 20, n_actions, generator=gen), dim=-1)
    return TrajectoryBatch(
        observations=torch.randn(b, 20, 4, generator=gen),
        actions=probs.argmax(-1),
        probs=probs,
        lengths=torch.full((b,), 20),
        level=1,
        source=torch.arange(4).repeat_interleave(n_skills),
    )


@pytest.mark.parametrize("n_actions", [2, 3])
def test_repulsion_labels_flip_exactly_the_band(n_actions):
    batch = pair_sets(5, n_actions, seed=0)
    before = batch.actions.clone()
    out = apply_repulsion_labels(batch, n_actions, np.random.default_rng(0))
    assert out is batch
    conf = batch.probs.max(-1).values.double().numpy()
    source = batch.source.numpy()
    flipped = (batch.actions != before).numpy()
    assert not flipped[source == 0].any()  # argmax rows keep their labels
    for label, name in enumerate(PRIMITIVE_SETS[1:], start=1):
        rows = source == label
        np.testing.assert_array_equal(flipped[rows], confidence_band_mask(conf[rows], *REPULSION_RANKS[name]))
    if n_actions == 2:
        torch.testing.assert_close(batch.actions[torch.from_numpy(flipped)], 1 - before[torch.from_numpy(flipped)])


def test_repulsion_labels_hand_computed_bands():
    """Distinct confidences 0.51, 0.53, ..., 0.89: high flips ranks 7-9, mid 3-6, low 0-2, never rank >= 10."""
    perm = np.random.default_rng(1).permutation(20)
    conf = 0.51 + 0.02 * perm  # rank of pair j = perm[j]; no ties with 0.5
    p1 = torch.tensor(conf, dtype=torch.float32).repeat(4, 1)
    probs = torch.stack((1 - p1, p1), dim=-1)  # action 1 is the argmax everywhere
    batch = TrajectoryBatch(torch.zeros(4, 20, 4), probs.argmax(-1), probs, torch.full((4,), 20), 1, torch.arange(4))
    apply_repulsion_labels(batch, 2, np.random.default_rng(0))
    expected = {0: [], 1: [7, 8, 9], 2: [3, 4, 5, 6], 3: [0, 1, 2]}
    for row, ranks in expected.items():
        flipped_ranks = sorted(perm[(batch.actions[row] == 0).numpy()].tolist())
        assert flipped_ranks == ranks


@pytest.mark.parametrize("edge_cap", [10, None])
def test_repulsion_labels_edge_slots(edge_cap):
    n_skills = 4
    batch = pair_sets(n_skills, 2, seed=1)
    before = batch.actions.clone()
    conf = batch.probs.max(-1).values.double().numpy()
    n_edges = np.tile([0, 4, 14, 30], 4)  # per row; 14 and 30 exceed the 10 edge slots
    apply_repulsion_labels(batch, 2, np.random.default_rng(2), n_edges, edge_cap=edge_cap)
    flipped = (batch.actions != before).numpy()
    source = batch.source.numpy()
    assert not flipped[source == 0].any()  # argmax rows are never flipped, edges or not
    slots = np.arange(20)
    for label, name in enumerate(PRIMITIVE_SETS[1:], start=1):
        rows = np.flatnonzero(source == label)
        band = confidence_band_mask(conf[rows], *REPULSION_RANKS[name])
        limit = n_edges[rows] if edge_cap is None else np.minimum(n_edges[rows], 10)
        np.testing.assert_array_equal(flipped[rows], band | (slots[None] < limit[:, None]))
        edge_rows = rows[n_edges[rows] == 30]
        if edge_cap is None:
            assert flipped[edge_rows].all()  # the reference: >= 10 falls flip all 20 labels
        else:
            assert flipped[edge_rows, :10].all()
            np.testing.assert_array_equal(flipped[edge_rows, 10:], band[n_edges[rows] == 30, 10:])


# --------------------------------------------------------------------------------------------
# level >= 2 sets


class LevelSetsRecorder:
    """Records the warm-ups and the main rollout (with the sub-skill codes in force) of sample_level_sets."""

    def __init__(self, monkeypatch):
        self.warmups: list[tuple[np.ndarray, np.ndarray, int]] = []
        self.codes: dict[int, torch.Tensor] = {}
        real_rollout, real_warm = level_sets_mod.rollout, level_sets_mod.warm_up_states

        def rollout(hierarchy, level, skills, env, **kwargs):
            batch, codes = real_rollout(hierarchy, level, skills, env, record_codes=True, **kwargs)
            self.codes = codes
            return batch, codes

        def warm_up_states(*args, **kwargs):
            states, usable, steps = real_warm(*args, **kwargs)
            self.warmups.append((states.copy(), usable.copy(), steps))
            return states, usable, steps

        monkeypatch.setattr(level_sets_mod, "rollout", rollout)
        monkeypatch.setattr(level_sets_mod, "warm_up_states", warm_up_states)


VARIANTS = [FROM_RESET, StartVariant(2, None), StartVariant(2, 1), StartVariant(3, 1)]


@pytest.mark.parametrize("level", [2, 3])
@pytest.mark.parametrize("replace_prob", [0.0, 1.0])
def test_sample_level_sets_layout_codes_and_starts(models, grid, monkeypatch, level, replace_prob):
    new, old = models
    skills = grid[[1, 4, 7, 10, 13, 14]]
    n, n_rep = len(skills), 2
    per = 1 + n_rep
    rec = LevelSetsRecorder(monkeypatch)
    ctx = context(new, env_factory(), np.random.default_rng(4), torch.Generator().manual_seed(4), grid=grid, old=old)
    batch, steps = sample_level_sets(
        ctx,
        level,
        skills,
        VARIANTS,
        n_rep,
        replace_prob=replace_prob,
        repulsion_replace_prob=0.5,
    )
    total = len(VARIANTS) * per * n
    horizon = new.horizon(level)
    assert len(batch) == total and batch.observations.shape == (total, horizon, 4) and batch.level == level
    # row layout: source = variant_index * (1 + n_rep) + set, every set holding the skills in order
    torch.testing.assert_close(batch.source, torch.arange(len(VARIANTS) * per).repeat_interleave(n))
    torch.testing.assert_close(batch.skills, skills.repeat(len(VARIANTS) * per, 1))
    assert len(rec.warmups) == 3  # one batched old-model warm-up per warm-up variant
    assert steps == batch.n_steps + sum(s for *_, s in rec.warmups)

    # start states: reset variant from reset; warm-up variants where the warm-up ended, or reset if it fell
    first = batch.observations[:, 0].double().numpy()
    assert np.abs(first[: per * n]).max() <= RESET_BOUND
    usable_all = []
    for k, (states, usable, _) in zip(range(1, len(VARIANTS)), rec.warmups):
        rows = slice(k * per * n, (k + 1) * per * n)
        np.testing.assert_array_equal(first[rows][usable], states[usable].astype(np.float32))
        assert np.abs(first[rows][~usable]).max(initial=0.0) <= RESET_BOUND
        if usable.any():
            moved = np.abs(first[rows][usable][:, :2]).max(axis=1) > RESET_BOUND  # |x| or |x_dot|
            assert moved.mean() >= 0.9
        usable_all.append(usable)
    # a fresh old model falls within a 70-step warm-up but not within 7 steps: both branches ran
    assert not usable_all[0].any() and usable_all[1].all()

    # sub-skill codes: the top decoder's choice, replaced by N(0, I) draws in random / repulsion rows
    top_period = new.sub_skill_period(level)
    chosen = rec.codes[level - 1]  # (total, T, latent), zeros in the padding
    replaced, decisions = np.zeros(total), np.zeros(total)
    with torch.no_grad():
        for row in range(total):
            starts = range(0, int(batch.lengths[row]), top_period)
            for t in starts:
                own = new.sub_skill(level, batch.observations[row, t], batch.skills[row])
                code = chosen[row, t]
                decisions[row] += 1
                replaced[row] += not torch.allclose(code, own, atol=1e-5)
                end = min(t + top_period, int(batch.lengths[row]))
                assert (chosen[row, t:end] == code).all()  # held for the whole period
            if level == 3:  # below the top, z1 always comes from f_2 (also in repulsion rows)
                for t in range(0, int(batch.lengths[row]), 7):
                    f2 = new.sub_skill(2, batch.observations[row, t], chosen[row, t])
                    torch.testing.assert_close(rec.codes[1][row, t], f2, atol=1e-5, rtol=1e-5)
    set_index = batch.source.numpy() % per
    argmax_rows, rep_rows = set_index == 0, set_index != 0
    assert (decisions > 0).all()
    if replace_prob == 0.0:
        assert replaced[argmax_rows].sum() == 0
    else:
        np.testing.assert_array_equal(replaced[argmax_rows], decisions[argmax_rows])
    share = replaced[rep_rows].sum() / decisions[rep_rows].sum()
    assert 0.3 < share < 0.7  # repulsion_prob 0.5 per sub-skill choice


class StatelessCartPole(BatchCartPoleMod):
    """CartPole-mod's twin declaring no state access, as an env without get/set_state (envpool) does."""

    supports_state = False

    def set_state(self, states, mask=None):
        raise NotImplementedError("this env cannot set its state")


def test_warm_ups_in_place_leave_the_copies_where_the_next_rollout_starts(models):
    new, old = models
    env = StatelessCartPole(6, seed=0)
    env.reset()
    rows = np.array([True, True, True, False, False, False])
    usable, steps = warm_up_in_place(old, 2, torch.zeros(6, 2), env, rows, n_top_steps=1)
    assert steps == 7 * 3 and usable.tolist() == rows.tolist()  # a fresh model survives one 7-step period
    where = env.get_state()  # the twin itself can tell; the samplers never ask it
    batch, _ = rollout(new, 2, torch.zeros(6, 2), env, continue_mask=usable)
    first = batch.observations[:, 0].double().numpy()
    np.testing.assert_array_equal(first[usable], where[usable].astype(np.float32))
    assert np.abs(where[usable][:, :2]).max(axis=1).min() > RESET_BOUND  # they did move
    assert np.abs(first[~usable]).max() <= RESET_BOUND  # the others from reset
    assert batch.final_states is None  # an env without state access reports none
    with pytest.raises(ValueError, match="not both"):
        rollout(new, 2, torch.zeros(6, 2), env, start_states=where, continue_mask=usable)


def test_level_sets_warm_up_in_place_on_an_env_without_state_access(models, grid):
    """Same start distribution without writing a state: warm rows continue, fallen and reset rows reset."""
    new, old = models
    skills = grid.repeat(2, 1)  # 32 rows per set
    variants = [FROM_RESET, StartVariant(2, 1), StartVariant(2, None, share=0.5)]
    made = []

    def factory(n):
        made.append(StatelessCartPole(n, seed=len(made)))
        return made[-1]

    ctx = context(new, factory, np.random.default_rng(5), grid=grid, old=old, state_access=False)
    batch, steps = sample_level_sets(ctx, 2, skills, variants, 1, repulsion_replace_prob=0.5)
    assert len(made) == 1 and len(batch) == 3 * 2 * 32  # one env batch: warm-ups ran in its copies
    first = batch.observations[:, 0].double().numpy()
    moved = np.abs(first[:, :2]).max(axis=1) > RESET_BOUND
    per = 2 * 32
    assert not moved[:per].any()  # the reset variant
    assert moved[per:2 * per].mean() >= 0.9  # one 7-step period: every warm-up survives
    # the full-horizon partial share: about half the rows warmed up, and a fresh model's long warm-ups fall
    assert moved[2 * per:].sum() <= 0.75 * per
    assert steps > batch.n_steps + 7 * per


def test_partial_share_warms_up_only_a_subset(models, grid, monkeypatch):
    """``StartVariant(share=...)``: a random share of the rows starts warm, the rest from reset (warm_start_share)."""
    new, old = models
    skills = grid.repeat(4, 1)  # 64 rows
    rec = LevelSetsRecorder(monkeypatch)
    variant = StartVariant(2, 1, share=0.5)  # one 7-step period: a fresh model survives it
    assert variant.name == "warm2x1@0.5" and StartVariant(2, 1).name == "warm2x1"
    ctx = context(new, env_factory(), np.random.default_rng(3), torch.Generator().manual_seed(3), grid=grid, old=old)
    batch, steps = sample_level_sets(ctx, 2, skills, [variant], 0)
    (_states, usable, warm_steps), = rec.warmups
    n_warm = len(usable)
    assert 16 < n_warm < 48  # about half of the 64 rows ran the (one, batched) warm-up
    assert warm_steps == 7 * n_warm and steps == batch.n_steps + warm_steps
    first = batch.observations[:, 0].double().numpy()
    moved = np.abs(first[:, :2]).max(axis=1) > RESET_BOUND
    assert moved.sum() <= n_warm and moved.sum() >= 0.9 * usable.sum()
    assert np.abs(first[~moved]).max() <= RESET_BOUND  # every other row from reset
    with pytest.raises(ValueError, match=r"WarmStart.share must be in \(0, 1\]"):
        WarmStart(1.5)

"""Primitive-level samplers (docs/algorithm.md, section 3.2): (state, action) pair sets for the level-1 VAE.

A primitive skill is judged by what it does in states it did not choose, so the pairs come from
states reached by OTHER behaviour: either filler skills (non-bootstrap sampler) or old-model
rollouts of a higher level (bootstrap sampler, so primitives learn in the states the hierarchy
actually visits). The skill's own greedy action is the label; repulsion sets flip some labels.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.sampling.context import SamplingContext
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.repulsion import (
    REPULSION_RANKS,
    bootstrap_positions,
    confidence_band_mask,
    edge_flip_mask,
    flip_actions,
    flip_continuous_actions,
)
from sb3_hlsl.sampling.rollout import rollout

#: the four primitive data sets of an iteration, in ``TrajectoryBatch.source`` order
PRIMITIVE_SETS = ("argmax", "high", "mid", "low")


def _pairs_batch(obs: Tensor, probs: Tensor, z: Tensor, n_sets: int, continuous: bool = False) -> TrajectoryBatch:
    """Pairs labelled with the greedy action of ``probs`` (the primitive under each row's skill).

    ``continuous``: ``probs`` are the policy's mean actions, which are then the labels themselves.
    """
    b, p, _ = obs.shape
    source = torch.arange(n_sets).repeat_interleave(b // n_sets)
    return TrajectoryBatch(
        observations=obs,
        actions=probs.clone() if continuous else probs.argmax(-1),
        probs=probs,
        lengths=torch.full((b,), p, dtype=torch.long),
        level=1,
        source=source,
        skills=z.clone(),
    )


def random_action_pairs(
    ctx: SamplingContext, n_sequences: int, n_pairs: int, held: bool = False
) -> tuple[TrajectoryBatch, int]:
    """The first primitive data: from reset, ``n_pairs`` uniformly random actions (reset on a fall).

    On a box of actions the draws are uniform over the box (normalised: [-1, 1]^A), and each is its
    own "policy output" (as a one-hot is for a discrete draw). ``held``: one draw per sequence, held
    for its ``n_pairs`` steps (``TrainSettings.random_actions="held"``).
    """
    env, spec = ctx.env_factory(n_sequences), ctx.hierarchy.actions
    n_actions = spec.n
    obs_np = env.reset()
    obs = torch.zeros(n_sequences, n_pairs, obs_np.shape[1])
    actions: np.ndarray
    steps = 1 if held else n_pairs  # fresh draws per sequence
    if spec.continuous:
        actions = ctx.rng.uniform(-1.0, 1.0, size=(n_sequences, steps, n_actions)).astype(np.float32)
    else:
        actions = ctx.rng.integers(0, n_actions, size=(n_sequences, steps))
    if held:
        actions = np.repeat(actions, n_pairs, axis=1)
    for t in range(n_pairs):
        obs[:, t] = torch.from_numpy(np.asarray(obs_np, dtype=np.float32))
        obs_np, terminated = env.step(spec.to_env(actions[:, t]))
        if terminated.any():
            obs_np = env.reset(terminated)
    if spec.continuous:
        acts = torch.from_numpy(actions)
        probs = acts.clone()
    else:
        acts = torch.from_numpy(actions).long()
        probs = torch.nn.functional.one_hot(acts, n_actions).float()
    batch = TrajectoryBatch(obs, acts, probs, torch.full((n_sequences,), n_pairs, dtype=torch.long), level=1)
    return batch, n_sequences * n_pairs


def nonbootstrap_pairs(
    ctx: SamplingContext, skills: Tensor, filler_pool: Tensor, n_sets: int, n_rounds: int, block: int
) -> tuple[TrajectoryBatch, int]:
    """Non-bootstrap sampler: per skill z*, rounds of [``block`` steps of z*, ``block`` of a filler].

    One reset per copy, then reset-and-continue on a fall. The pair kept per round is the FIRST
    step of z*'s block: z*'s greedy action in a state the filler led to. ``n_sets`` independent
    copies of every skill run in ONE batched rollout (rows set-major: set s = rows s*N .. s*N+N-1).
    Returns the pairs (``n_sets * N`` rows of ``n_rounds`` pairs) and the env steps used.
    """
    n = skills.shape[0]
    b = n_sets * n
    z = skills.repeat(n_sets, 1)  # (B, latent)
    fillers = filler_pool[torch.from_numpy(ctx.rng.integers(0, filler_pool.shape[0], size=(b, n_rounds)))]
    # Per-step code schedule (B, n_rounds * 2 * block, latent): [z*] * block + [filler_r] * block per round.
    own = z[:, None, None, :].expand(b, n_rounds, block, -1)
    fill = fillers[:, :, None, :].expand(b, n_rounds, block, -1)
    codes = torch.stack((own, fill), dim=2).reshape(b, n_rounds * 2 * block, -1)
    batch, _ = rollout(ctx.hierarchy, 1, codes, ctx.env_factory(b), mode="reset")
    keep = torch.arange(n_rounds) * 2 * block
    # At these positions z* is the acting code, so the rollout's own probabilities are the labels.
    pairs = _pairs_batch(batch.observations[:, keep], batch.probs[:, keep], z, n_sets, ctx.hierarchy.continuous)
    return pairs, b * codes.shape[1]


def bootstrap_pairs(
    ctx: SamplingContext,
    skills: Tensor,
    n_sets: int,
    bootstrap_level: int,
    *,
    buffer_len: int,
    level2_share: float,
    random_split: bool = True,
) -> tuple[TrajectoryBatch, int, np.ndarray]:
    """Bootstrap sampler: pairs in states the old hierarchy visits, labelled by the new primitive.

    Per copy, old-model argmax rollouts of random grid skills (stop mode, reset between runs) fill
    a ``buffer_len``-step buffer; a share ``level2_share`` of the copies use level-2 rollouts, the
    rest ``bootstrap_level`` rollouts. 20 positions are chosen (10 just before recorded falls,
    10 at random) and ONLY those are relabelled (fix c: no relabelling of the whole buffer and no
    dummy env steps). Returns (pairs, env steps, number of edge positions per row).

    :param random_split: fix e: choose the level-2 copies at random instead of the first 40% of
        the grid-ordered skill list (which correlates with the first latent coordinate).
    ``ctx.old`` runs the rollouts on grid skills drawn by ``ctx.grid_codes`` (bug d lives there).
    """
    hierarchy, old, rng = ctx.hierarchy, ctx.old, ctx.rng
    if old is None:
        raise ValueError("the bootstrap sampler needs the frozen old model (SamplingContext.old)")
    n = skills.shape[0]
    b = n_sets * n
    z = skills.repeat(n_sets, 1)
    uses_level = np.full(b, bootstrap_level, dtype=np.int64)
    if bootstrap_level != 2:
        n_level2 = int(np.ceil(level2_share * n - 1e-9))
        for s in range(n_sets):
            rows = rng.permutation(n)[:n_level2] if random_split else np.arange(n_level2)
            uses_level[s * n + rows] = 2
    obs_dim = hierarchy.obs_dim
    buffer = torch.zeros(b, buffer_len, obs_dim)
    filled = np.zeros(b, dtype=np.int64)
    ends: list[list[int]] = [[] for _ in range(b)]
    env_steps = 0
    for level in np.unique(uses_level):
        rows = np.flatnonzero(uses_level == level)
        env = ctx.env_factory(len(rows))
        t_axis = np.arange(old.horizon(int(level)))
        while (filled[rows] < buffer_len).any():
            active = filled[rows] < buffer_len
            codes = ctx.grid_codes(len(rows))
            batch, _ = rollout(old, int(level), codes, env, active=active, generator=ctx.generator)
            env_steps += batch.n_steps
            lengths = batch.lengths.numpy()
            start = filled[rows]
            take = (t_axis[None] < lengths[:, None]) & (start[:, None] + t_axis[None] < buffer_len)
            r_idx, t_idx = np.nonzero(take)
            buffer[rows[r_idx], start[r_idx] + t_idx] = batch.observations[r_idx, t_idx]
            end = start + lengths
            assert batch.terminated is not None
            for r in np.flatnonzero(batch.terminated.numpy() & active & (end < buffer_len)):
                ends[rows[r]].append(int(end[r]))
            filled[rows] = np.where(active, end, filled[rows])
    positions, n_edges = bootstrap_positions([np.asarray(e, dtype=np.int64) for e in ends], buffer_len, rng=rng)
    obs = buffer[torch.arange(b).unsqueeze(1), torch.from_numpy(positions)]  # (B, 20, obs_dim)
    with torch.no_grad():
        policy = hierarchy.primitive_policy(obs, z.unsqueeze(1).expand(-1, obs.shape[1], -1))
    return _pairs_batch(obs, policy, z, n_sets, hierarchy.continuous), env_steps, n_edges


def apply_repulsion_labels(
    batch: TrajectoryBatch,
    n_actions: int,
    rng: np.random.Generator,
    n_edges: np.ndarray | None = None,
    edge_cap: int | None = 10,
) -> TrajectoryBatch:
    """Flip labels of the repulsion rows (source 1, 2, 3 = high, mid, low) in place and return the batch.

    Rollouts stay greedy; only the recorded labels change, at the pairs whose confidence falls in
    the set's rank band (plus, for bootstrap data, the slots just before a fall). On a box of
    actions (float labels (B, P, A)) the confidence is how far the mean action is from the box's
    centre, and a flipped label is drawn from the opposite half of the box
    (:func:`~sb3_hlsl.sampling.repulsion.flip_continuous_actions`; docs/deviations.md, section 6).
    """
    continuous = batch.actions.is_floating_point()
    actions = batch.actions.numpy().copy()
    if continuous:
        confidence = batch.probs.abs().mean(-1).double().numpy()  # (B, P): |mean| in [0, 1]
    else:
        confidence = batch.probs.max(-1).values.double().numpy()
    source = batch.source.numpy()
    for label, name in enumerate(PRIMITIVE_SETS):
        if name == "argmax":
            continue
        rows = np.flatnonzero(source == label)
        if rows.size == 0:
            continue
        lo, hi = REPULSION_RANKS[name]
        flip = confidence_band_mask(confidence[rows], lo, hi)
        if n_edges is not None:
            flip |= edge_flip_mask(n_edges[rows], actions.shape[1], cap=edge_cap)
        if continuous:
            actions[rows] = flip_continuous_actions(actions[rows], flip, rng)
        else:
            actions[rows] = flip_actions(actions[rows], flip, n_actions, rng)
    batch.actions = torch.from_numpy(actions) if continuous else torch.from_numpy(actions).long()
    return batch

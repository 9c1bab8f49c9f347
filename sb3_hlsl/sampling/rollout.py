"""Batched hierarchical rollouts (docs/algorithm.md, section 1): B skills of one level, one network call per time step.

A level-L skill z_L re-selects its sub-skill z_{L-1} = f_L(s_t, z_L) from the CURRENT state every
``sub_skill_period(L)`` steps (49 at level 3), which re-selects z_{L-2} every
``sub_skill_period(L-1)`` steps (7), down to the primitive policy that acts every step.
:class:`~sb3_hlsl.model.skill_stack.SkillStack` holds these per-copy codes and step counters;
rollouts and ``HLSL.predict`` both act through it, so sampling in training and acting after it are
the same code.

Variants of the reference are one mechanism here: ``replace_prob`` is the per-copy probability
that the TOP level's chosen sub-skill is replaced by a N(0, I) draw whenever it is selected:
0 = argmax rollout, 0.5 = repulsion, 1 = the "random sub-skill" rollout. Mixing values in one
batch runs the argmax and repulsion sets of an iteration as ONE rollout.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.model.skill_stack import SkillStack
from sb3_hlsl.sampling.data import PAD_PROB, TrajectoryBatch

RolloutMode = Literal["stop", "reset"]


def rollout_length(hierarchy: SkillHierarchy, level: int, n_top_steps: int | None = None) -> int:
    """Steps of a level-``level`` rollout: its horizon, or ``n_top_steps`` top-level periods."""
    if n_top_steps is None:
        return hierarchy.horizon(level)
    if n_top_steps < 1:
        raise ValueError(f"n_top_steps must be >= 1, got {n_top_steps}")
    return n_top_steps * hierarchy.sub_skill_period(level)


@torch.no_grad()
def rollout(
    hierarchy: SkillHierarchy,
    level: int,
    skills: Tensor,
    env: BatchEnv,
    *,
    n_steps: int | None = None,
    n_top_steps: int | None = None,
    replace_prob: Tensor | float | None = None,
    start_states: np.ndarray | None = None,
    start_mask: np.ndarray | None = None,
    continue_mask: np.ndarray | None = None,
    mode: RolloutMode = "stop",
    deterministic: bool = True,
    generator: torch.Generator | None = None,
    record_codes: bool = False,
    active: np.ndarray | None = None,
) -> tuple[TrajectoryBatch, dict[int, Tensor]]:
    """Run B level-``level`` skills on the B copies of ``env`` at once.

    :param skills: (B, latent) top codes; at level 1 also (B, T, latent), a code per step.
    :param n_steps: level 1 only: steps to run (default: the code schedule's length, else 7).
    :param n_top_steps: run only this many top-level periods (the warm-up "top length" override).
    :param replace_prob: scalar or (B,) probability of replacing the top level's sub-skill choice by
        a N(0, I) draw (0 argmax, 0.5 repulsion, 1 random sub-skills). Ignored at level 1.
    :param start_states: (B, S) env states to start from (e.g. where another rollout ended);
        rows outside ``start_mask`` are reset instead. None: every copy is reset.
    :param continue_mask: (B,) bool, instead of ``start_states``: these copies go on from where the
        env left them (the end of an earlier rollout on the same env), the others are reset. This
        needs no state access, so it works on envs that cannot set their state (envpool).
    :param mode: "stop": a copy stops at termination (the rest is padding); "reset": it is reset
        and continues (the trajectory then spans episodes; lengths are all T).
    :param deterministic: argmax actions (ties -> the lowest action) or sampled ones.
    :param record_codes: also return, per level l < ``level``, the code in force at each step.
    :param active: (B,) bool, stop mode only: copies outside it do not run at all (length 0), so a
        caller can keep one env batch while only some copies still need data.
    :returns: the trajectories and ``{l: (B, T, latent)}`` codes (empty unless ``record_codes``).
    """
    hierarchy.config.check_level(level)
    b = skills.shape[0]
    if b != env.num_envs:
        raise ValueError(f"{b} skills but the batch env has {env.num_envs} copies; they must match")
    env_shape = tuple(env.observation_space.shape or ())
    if env_shape != (hierarchy.obs_dim,):
        raise ValueError(
            f"the env's observations have shape {env_shape}, but the model was trained on observations of shape "
            f"({hierarchy.obs_dim},): measure or run a model on the env it was trained on (model.train_env_id)"
        )
    step_codes = level == 1 and skills.dim() == 3
    if level == 1:
        t_max = skills.shape[1] if step_codes else (n_steps or hierarchy.horizon(1))
    else:
        t_max = rollout_length(hierarchy, level, n_top_steps)
    if isinstance(replace_prob, float | int):
        replace_prob = torch.full((b,), float(replace_prob))
    stack = SkillStack(hierarchy, level, skills[:, 0] if step_codes else skills, replace_prob, generator)

    if continue_mask is not None:
        if start_states is not None:
            raise ValueError("give start_states or continue_mask, not both")
        fresh = ~np.asarray(continue_mask, dtype=bool)
        obs_np = env.reset(fresh) if fresh.any() else env.observe()
    elif start_states is None:
        obs_np = env.reset()
    else:
        obs_np = env.set_state(start_states, start_mask)
        if start_mask is not None and not start_mask.all():
            obs_np = env.reset(~start_mask)

    obs_dim, n_actions, spec = hierarchy.obs_dim, hierarchy.n_actions, hierarchy.actions
    observations = torch.zeros(b, t_max, obs_dim)
    if spec.continuous:  # normalised actions and the policy's means, (B, T, A) each
        actions = torch.zeros(b, t_max, n_actions)
        probs = torch.zeros(b, t_max, n_actions)
    else:
        actions = torch.zeros(b, t_max, dtype=torch.long)
        probs = torch.full((b, t_max, n_actions), PAD_PROB)
    codes_seen = {lv: torch.zeros(b, t_max, hierarchy.latent_dim) for lv in range(1, level)} if record_codes else {}
    lengths = np.full(b, t_max, dtype=np.int64)
    alive = np.ones(b, dtype=bool)
    if active is not None:
        if mode != "stop":
            raise ValueError("active= is only supported in stop mode")
        alive = np.asarray(active, dtype=bool).copy()
        lengths[~alive] = 0
    ended = np.zeros(b, dtype=bool)

    for t in range(t_max if alive.any() else 0):
        obs = torch.from_numpy(np.asarray(obs_np, dtype=np.float32))
        a, p = stack.act(obs, deterministic, code=skills[:, t] if step_codes else None)
        observations[:, t] = obs
        actions[:, t] = a
        probs[:, t] = p
        for lv in codes_seen:
            codes_seen[lv][:, t] = stack.codes[lv]
        env_actions = spec.to_env(a.numpy())
        if mode == "stop":
            obs_np, terminated = env.step(env_actions, alive)
            newly = terminated & alive
            lengths[newly] = t + 1
            ended |= newly
            alive &= ~terminated
            if not alive.any():
                break
        else:
            obs_np, terminated = env.step(env_actions)
            if terminated.any():
                ended |= terminated
                obs_np = env.reset(terminated)

    lengths_t = torch.from_numpy(lengths)
    pad = torch.arange(t_max).unsqueeze(0) >= lengths_t.unsqueeze(1)  # (B, T)
    observations[pad] = 0.0
    actions[pad] = 0
    probs[pad] = 0.0 if spec.continuous else PAD_PROB
    for lv in codes_seen:
        codes_seen[lv][pad] = 0.0
    batch = TrajectoryBatch(
        observations=observations,
        actions=actions,
        probs=probs,
        lengths=lengths_t,
        level=level,
        terminated=torch.from_numpy(ended),
        final_states=_final_states(env),
        skills=(skills[:, 0] if step_codes else skills).clone(),
        final_observations=env.observe(),
    )
    return batch, codes_seen


def _final_states(env: BatchEnv) -> np.ndarray | None:
    """Where every copy ended, or None for envs that cannot report their state (warm-ups run in place then)."""
    if not has_state_access(env):
        return None
    try:
        return env.get_state()
    except NotImplementedError:
        return None


def has_state_access(env: BatchEnv) -> bool:
    """Whether ``env`` can report and set its state (``supports_state``; True unless it says otherwise)."""
    return bool(getattr(env, "supports_state", True))


@torch.no_grad()
def warm_up_in_place(
    hierarchy: SkillHierarchy,
    level: int,
    skills: Tensor,
    env: BatchEnv,
    rows: np.ndarray,
    n_top_steps: int | None = None,
    generator: torch.Generator | None = None,
) -> tuple[np.ndarray, int]:
    """Run the warm-up skills on the copies ``rows`` of ``env`` itself and leave them where they end.

    The state-free twin of :func:`warm_up_states`: the next rollout on the same env continues
    these copies (``continue_mask``) instead of writing their states back. Only ``rows`` are reset
    and stepped; the other copies are untouched, so several warm-ups can share one env.

    :param skills: (B, latent) codes for all B copies (rows outside ``rows`` are ignored).
    :param rows: (B,) bool, the copies to warm up.
    :returns: ``(usable (B,) bool, env_steps)``: usable where the warm-up ran and did not terminate.
    """
    rows = np.asarray(rows, dtype=bool)
    batch, _ = rollout(
        hierarchy, level, skills, env, n_top_steps=n_top_steps, continue_mask=~rows, active=rows, generator=generator
    )
    assert batch.terminated is not None
    return rows & ~batch.terminated.numpy(), batch.n_steps


@torch.no_grad()
def warm_up_states(
    hierarchy: SkillHierarchy,
    level: int,
    skills: Tensor,
    env: BatchEnv,
    n_top_steps: int | None = None,
    generator: torch.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Run a (usually old-model) level-``level`` skill from reset and hand back where it ended.

    Varies the start states of the next rollout (docs/algorithm.md, section 3.2). Returns ``(states (B, S),
    usable (B,) bool, env_steps)``: ``usable`` is False where the warm-up terminated, which the
    next rollout resets instead (as the reference does).
    """
    batch, _ = rollout(hierarchy, level, skills, env, n_top_steps=n_top_steps, generator=generator)
    assert batch.terminated is not None
    # get_state() again, not batch.final_states: an env without state access raises its clear error here.
    return env.get_state(), ~batch.terminated.numpy(), batch.n_steps

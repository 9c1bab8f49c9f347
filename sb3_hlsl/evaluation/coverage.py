"""METRA's state coverage: how many 1 x 1 m cells of the body's position a level's skills reach.

METRA (Park et al., 2024) and LSD compare skill discovery methods by the number of distinct 1 x 1
cells of the torso's x (or x-y) position visited by a fixed number of trajectories with random
skills. A count is what a downstream agent cares about: how much of the world the skills can
take it to. Alone it says little (a random policy also wanders), so it is reported beside the same
count for uniformly random actions over the same number of env steps: the ratio is the gain of
the level's skills over no skills at all.

Which dimensions hold the position is the env's :class:`~sb3_hlsl.envs.descriptor.EnvDescriptor`
(``behaviour_dims``: MuJoCo's torso x or x-y, CartPole's cart x); an env without one has no coverage.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.envs.descriptor import EnvDescriptor
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.model.latent import DEFAULT_LATENT_SCALE
from sb3_hlsl.sampling.rollout import rollout

__all__ = ["CoverageResult", "cells_visited", "random_action_cells", "state_coverage", "uniform_random_actions"]

#: METRA's protocol: 48 trajectories of random skills
DEFAULT_TRAJECTORIES = 48


@dataclass(frozen=True)
class CoverageResult:
    """Cells visited by a level's random skills and by random actions, over the same env steps.

    :param cells: distinct ``cell`` x ``cell`` cells of the position visited by the skills.
    :param random_cells: the same for uniformly random actions over ``random_env_steps``.
    :param ratio: ``cells / random_cells``.
    :param env_steps: steps the skill trajectories took (they stop where an episode ends).
    :param dims: the observation dimensions counted (x, or x and y).
    """

    level: int
    cells: int
    random_cells: int
    ratio: float
    env_steps: int
    random_env_steps: int
    n_trajectories: int
    horizon: int
    cell: float
    dims: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["dims"] = list(self.dims)
        return values


def cells_visited(positions: np.ndarray, cell: float = 1.0) -> int:
    """Distinct ``cell``-sized cells among ``positions`` ``(N, d)`` (rows of NaN are skipped)."""
    p = np.asarray(positions, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        return 0
    return len(np.unique(np.floor(p / cell).astype(np.int64), axis=0))


def uniform_random_actions(space: Any, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniformly random actions of a ``Discrete`` (indices) or ``Box`` (float32 rows) action space."""
    if hasattr(space, "n"):
        return rng.integers(0, int(space.n), size=n)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


def random_action_cells(
    env: Any, n_copies: int, env_steps: int, dims: tuple[int, ...], cell: float = 1.0, seed: int = 0
) -> tuple[int, int]:
    """Cells visited by uniformly random actions on ``n_copies`` copies until ``env_steps`` steps are spent.

    Each copy restarts from reset when its episode ends, as a random agent's episodes would, so
    the random actions get exactly the skills' env steps. Returns ``(cells, env steps)``.
    """
    batch = make_batch_env(env, n_copies, seed=seed, time_limit=False)
    rng = np.random.default_rng(seed)
    try:
        obs = batch.reset()
        seen = [obs[:, dims]]
        steps_each = -(-env_steps // n_copies)  # ceil: every copy the same number of steps
        space = batch.action_space
        for _ in range(steps_each):
            obs, ended = batch.step(uniform_random_actions(space, n_copies, rng))
            seen.append(obs[:, dims])
            if ended.any():
                obs = batch.reset(ended)
        return cells_visited(np.concatenate(seen), cell), steps_each * n_copies
    finally:
        batch.close()


@torch.no_grad()
def state_coverage(
    hierarchy: SkillHierarchy,
    level: int,
    env: Any,
    descriptor: EnvDescriptor,
    n_trajectories: int = DEFAULT_TRAJECTORIES,
    cell: float = 1.0,
    latent_scale: float = DEFAULT_LATENT_SCALE,
    seed: int = 0,
) -> CoverageResult | None:
    """METRA's coverage of ``level``: ``n_trajectories`` skills with codes uniform on the latent square.

    Each trajectory runs one skill for the level's horizon from reset (deterministic actions),
    stopping where its episode ends; positions are read from the observations' ``behaviour_dims``.
    None when the env declares no position.

    :param env: an env id, Gymnasium env or factory (copies are made with ``make_batch_env``).
    :param latent_scale: half-width of the code square (``SkillWrapper``'s default).
    """
    dims = descriptor.behaviour_dims
    if not dims:
        return None
    if n_trajectories < 1 or not cell > 0:
        raise ValueError(f"need n_trajectories >= 1 and cell > 0, got {n_trajectories} and {cell}")
    rng = np.random.default_rng(seed)
    codes = torch.from_numpy(
        rng.uniform(-latent_scale, latent_scale, size=(n_trajectories, hierarchy.latent_dim)).astype(np.float32)
    )
    batch_env = make_batch_env(env, n_trajectories, seed=seed, time_limit=False)
    try:
        batch, _ = rollout(hierarchy, level, codes, batch_env, generator=torch.Generator().manual_seed(seed))
        last = batch_env.observe()[:, dims]  # where each trajectory ended (the step after its last record)
    finally:
        batch_env.close()
    obs = batch.observations.numpy()  # (B, T, D), zero padding after an episode ends
    t = np.arange(obs.shape[1])
    valid = t[None, :] < batch.lengths.numpy()[:, None]
    positions = np.concatenate([obs[valid][:, dims], last])
    skill_cells = cells_visited(positions, cell)
    steps = int(batch.n_steps)
    random_cells, random_steps = random_action_cells(env, n_trajectories, max(steps, 1), dims, cell, seed + 1)
    return CoverageResult(
        level=level, cells=skill_cells, random_cells=random_cells,
        ratio=skill_cells / max(random_cells, 1), env_steps=steps, random_env_steps=random_steps,
        n_trajectories=n_trajectories, horizon=hierarchy.horizon(level), cell=cell, dims=tuple(dims),
    )

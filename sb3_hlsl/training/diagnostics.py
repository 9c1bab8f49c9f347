"""Numbers that say how good a level's skills are, measured on the fixed latent grid.

The reference judges a trained level only qualitatively (videos and a latent-space plot). For
logging and for tests we want a few scalars per level instead, measured the same way the skill
selection scores the grid (docs/algorithm.md, section 3.1): ONE argmax rollout per grid skill,
from reset, of the level's full horizon (7 / 70 / 490 steps with the default hierarchy). From
those rollouts:

* how many skills keep the pole up for the whole horizon (``success_rate``) and the length
  distribution (median / mean) -- a level-2/3 skill is only useful if it survives its horizon;
* how far the cart travels (``x_final - x_0``) and how much that differs across skills
  (min / max / range / std) -- the networks never see ``x``, so a spread of travel distances means
  the skill space really encodes different behaviours rather than one "balance" skill.

The trainer already runs exactly these rollouts to select skills, so :func:`skill_metrics` accepts
them (``rollout_batch``) instead of sampling again. They live in ``training/`` because the trainer
logs them every iteration; :mod:`sb3_hlsl.evaluation` (reports, pictures) builds on them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.envs.descriptor import EnvDescriptor, env_descriptor
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.settings import TrainSettings

__all__ = ["SkillMetrics", "grid_posteriors", "metrics_from_batch", "skill_metrics"]

#: points per latent dimension of the default grid: the training grid's (20 x 20 = 400 skills)
DEFAULT_GRID_POINTS = TrainSettings().grid_points_per_dim


@dataclass(frozen=True)
class SkillMetrics:
    """Summary of one argmax rollout per grid skill of one level.

    :param level: the level whose skills were run.
    :param n_skills: number of grid skills (rollouts).
    :param horizon: the level's horizon, the length of a skill that never fails.
    :param success_rate: fraction of skills whose rollout reached ``horizon`` steps.
    :param median_length: median rollout length (steps).
    :param mean_length: mean rollout length (steps).
    :param travel_min: smallest cart travel ``x_final - x_0`` over the skills (None without a position).
    :param travel_max: largest cart travel.
    :param travel_range: ``travel_max - travel_min``: how different the skills' displacements are.
    :param travel_std: population standard deviation of the travel across skills.
    """

    level: int
    n_skills: int
    horizon: int
    success_rate: float
    median_length: float
    mean_length: float
    travel_min: float | None = None
    travel_max: float | None = None
    travel_range: float | None = None
    travel_std: float | None = None

    def to_dict(self) -> dict[str, float | int]:
        """Flat ``{name: number}`` for loggers (tensorboard, SB3's logger); travel keys only when measured."""
        return {key: value for key, value in asdict(self).items() if value is not None}


def _as_grid(grid: np.ndarray | Tensor | None, latent_dim: int) -> Tensor:
    """The grid as a float32 (N, latent_dim) tensor; the training's 20^latent_dim percentile grid by default."""
    if grid is None:
        grid = latent_grid(DEFAULT_GRID_POINTS, latent_dim)
    skills = torch.as_tensor(np.asarray(grid, dtype=np.float32))
    if skills.dim() != 2 or skills.shape[1] != latent_dim or skills.shape[0] < 1:
        raise ValueError(f"grid must have shape (N >= 1, {latent_dim}), got {tuple(skills.shape)}")
    return skills


def metrics_from_batch(
    batch: TrajectoryBatch, level: int, horizon: int, position_dim: int | None
) -> SkillMetrics:
    """Compute :class:`SkillMetrics` from already sampled grid rollouts (one row per skill, from reset).

    :param batch: the rollouts; ``final_states`` (else ``final_observations``) is needed when
        ``position_dim`` is not None.
    :param level: the level that produced them (recorded in the result).
    :param horizon: the level's horizon: a row of this length counts as a success.
    :param position_dim: observation (and state) dimension holding the position whose change is the
        travel (the env descriptor's ``position_dim``: 0 on CartPole-mod), or None for envs without
        one (the travel fields are then None).
    """
    if len(batch) == 0:
        raise ValueError("cannot compute skill metrics of an empty batch")
    lengths = batch.lengths.detach().cpu().numpy().astype(np.float64)  # (N,)
    if np.any(lengths > horizon):
        raise ValueError(f"rollout lengths exceed the horizon {horizon}: max is {int(lengths.max())}")
    travel: dict[str, float | None] = {}
    if position_dim is not None:
        final = batch.final_states if batch.final_states is not None else batch.final_observations
        if final is None:
            raise ValueError("the batch has no final_states; pass position_dim=None to skip the travel metrics")
        x_final = np.asarray(final, dtype=np.float64)[:, position_dim]  # (N,)
        x_0 = batch.observations[:, 0, position_dim].detach().cpu().numpy().astype(np.float64)  # (N,)
        moved = x_final - x_0
        travel = {
            "travel_min": float(moved.min()),
            "travel_max": float(moved.max()),
            "travel_range": float(moved.max() - moved.min()),
            "travel_std": float(moved.std()),
        }
    return SkillMetrics(
        level=int(level),
        n_skills=len(batch),
        horizon=int(horizon),
        success_rate=float(np.mean(lengths == horizon)),
        median_length=float(np.median(lengths)),
        mean_length=float(np.mean(lengths)),
        **travel,  # type: ignore[arg-type]
    )


def skill_metrics(
    hierarchy: SkillHierarchy,
    level: int,
    env: BatchEnv | gym.Env | str,
    grid: np.ndarray | Tensor | None = None,
    seed: int = 0,
    rollout_batch: TrajectoryBatch | None = None,
    descriptor: EnvDescriptor | None = None,
) -> SkillMetrics:
    """Run (or reuse) one argmax rollout per grid skill of ``level`` from reset and summarise them.

    :param hierarchy: the model whose level-``level`` skills are measured.
    :param level: the level (1 .. ``hierarchy.n_levels``); rollouts last ``hierarchy.horizon(level)`` steps.
    :param env: a ``BatchEnv`` with one copy per grid skill (used as is, its RNG advances), or a
        Gymnasium env / id from which one is built with :func:`make_batch_env` seeded by ``seed``.
    :param grid: (N, latent_dim) skill codes; default the 400-point training grid.
    :param seed: reset seed of the batch env built from a Gymnasium env / id (unused for a ``BatchEnv``).
    :param rollout_batch: the grid's argmax rollouts from reset, if already sampled (e.g. by the
        trainer's skill selection); then nothing is run and ``env`` is not touched.
    :param descriptor: where the env's position lives (travel metrics); None: the env's own
        ``hlsl_descriptor``. Rollouts without final states (an env that cannot report its state)
        get no travel metrics.
    """
    hierarchy.config.check_level(level)
    horizon = hierarchy.horizon(level)
    if rollout_batch is not None:
        if rollout_batch.level != level:
            raise ValueError(f"rollout_batch comes from level {rollout_batch.level}, not level {level}")
        if rollout_batch.horizon != horizon:
            raise ValueError(f"rollout_batch has {rollout_batch.horizon} steps, the level-{level} horizon is {horizon}")
        if grid is not None and len(rollout_batch) != len(grid):
            raise ValueError(f"rollout_batch has {len(rollout_batch)} rows but the grid {len(grid)} skills")
        return metrics_from_batch(rollout_batch, level, horizon, _position(rollout_batch, env, descriptor))

    skills = _as_grid(grid, hierarchy.latent_dim)
    # A BatchEnv is used as is; anything else is built here, seeded, and closed again.
    batch_env: BatchEnv
    if isinstance(env, BatchEnv) and not isinstance(env, gym.Env | str):
        owned, batch_env = False, env
    else:
        owned, batch_env = True, make_batch_env(env, skills.shape[0], seed, time_limit=False)
    if batch_env.num_envs != skills.shape[0]:
        raise ValueError(f"the batch env has {batch_env.num_envs} copies but the grid {skills.shape[0]} skills")
    try:
        batch, _ = rollout(hierarchy, level, skills, batch_env)
    finally:
        if owned:
            batch_env.close()
    return metrics_from_batch(batch, level, horizon, _position(batch, batch_env, descriptor))


def _position(batch: TrajectoryBatch, env: Any, descriptor: EnvDescriptor | None) -> int | None:
    """The position dimension for travel metrics: the descriptor's (or the env's), if the batch can show travel."""
    if batch.final_states is None and batch.final_observations is None:
        return None
    return (env_descriptor(env) if descriptor is None else descriptor).position_dim


@torch.no_grad()
def grid_posteriors(hierarchy: SkillHierarchy, level: int, batch: TrajectoryBatch) -> tuple[Tensor, Tensor]:
    """Posterior ``(mu, logvar)``, each (N, latent), of every grid rollout under the level's encoder.

    This is what the diagnostics plot draws: if the encoder maps skill ``z``'s trajectory back near
    ``z`` with a small sigma, the level's skills are distinguishable. Level 1 encodes the rollout's
    (state, action) pairs (its encoder has no lengths: early-ended rows include their zero padding,
    which at level 1 means a fall within 7 steps); levels >= 2 encode the padded trajectories with
    their lengths.
    """
    hierarchy.config.check_level(level)
    if level == 1:
        return hierarchy.encode(1, batch.observations, actions=batch.actions)
    return hierarchy.encode(level, batch.observations, lengths=batch.lengths)

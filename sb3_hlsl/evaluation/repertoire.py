"""The skill-repertoire probe: roll a model's skills out and measure whether a level's skill set is worth acting with.

:mod:`sb3_hlsl.training.diagnostics` says whether a level's grid skills survive and how far they
move the cart, one rollout per skill from reset. That cannot tell a rich repertoire from a thin one:
a level whose 16 skills are 2 behaviours with start-state noise on top, or whose second latent
dimension is dead, scores just as well. :func:`repertoire_metrics` measures what a downstream agent
needs (:class:`RepertoireMetrics`): distinguishable skills (N_eff), the use of every latent
dimension by the encoder and by the decoder, survival from reset and from *warm* states (where
another skill of the level left the cart, as chaining skills through ``SkillWrapper`` asks of
them), the length of episodes of chained random skills, consistency across start states,
steadiness and travel spread.

It rolls every skill out in ONE batch env (two rollouts: from reset, then from warm states) and
hands the trajectories to the pure estimators of :mod:`sb3_hlsl.evaluation.repertoire_stats`
(re-exported here). :class:`ProbeConfig` holds its sizes, seed and options.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from sb3_hlsl.envs.base import BatchEnv
from sb3_hlsl.envs.batch import make_batch_env
from sb3_hlsl.envs.descriptor import EnvDescriptor, EnvFactory, env_descriptor
from sb3_hlsl.evaluation.repertoire_stats import (
    BEHAVIOUR_FEATURES,
    CRUISE_SKIP,
    MI_BIAS_CORRECTION,
    behaviour_features,
    chained_episode_lengths,
    consistency,
    cruise_share,
    dimension_usage,
    generic_features,
    held_out_predictions,
    hold_still_share,
    locomotion_features,
    mutual_information,
    n_eff,
)
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.model.latent import DEFAULT_LATENT_SCALE
from sb3_hlsl.sampling.data import TrajectoryBatch
from sb3_hlsl.sampling.rollout import rollout
from sb3_hlsl.sampling.selection import latent_grid
from sb3_hlsl.training.diagnostics import grid_posteriors

# the probe, and the estimators of sb3_hlsl.evaluation.repertoire_stats (re-exported: importable from here)
__all__ = [
    "BEHAVIOUR_FEATURES",
    "CHAIN_STEPS",
    "CRUISE_SKIP",
    "MI_BIAS_CORRECTION",
    "ProbeConfig",
    "RepertoireMetrics",
    "behaviour_features",
    "chained_episode_lengths",
    "consistency",
    "cruise_share",
    "dimension_usage",
    "generic_features",
    "held_out_predictions",
    "hold_still_share",
    "locomotion_features",
    "mutual_information",
    "n_eff",
    "probe_survival",
    "repertoire_metrics",
]

#: CartPole-mod's episode: the primitive steps a chain of skills is measured over (composability)
CHAIN_STEPS = 1000


def _check_int(name: str, value: object, minimum: int) -> int:
    """``value`` as an int if it is an integer (not a bool) >= ``minimum``, else a ValueError naming the field."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"ProbeConfig.{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_positive(name: str, value: object) -> float:
    """``value`` as a float if it is a finite number > 0, else a ValueError naming the field."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"ProbeConfig.{name} must be a finite number > 0, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"ProbeConfig.{name} must be a finite number > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ProbeConfig:
    """What :func:`repertoire_metrics` rolls out and how: the sizes of its skill sets, its seed and its options.

    The defaults are what ``sb3-hlsl report``, TensorBoard logging and the repertoire benchmark use.
    Fields are checked (and integers / floats normalised) when the config is built.

    :param n_points: probe grid points per latent dimension: ``n_points ** latent_dim`` probe skills
        on the percentile grid (:func:`~sb3_hlsl.sampling.selection.latent_grid`); >= 1.
    :param n_starts: random reset states each probe skill runs from; >= 2, since N_eff is
        cross-validated across them.
    :param still_points: points per dimension of the still grid, a grid of ``SkillWrapper``'s action
        box ``[-1, 1]^latent_dim`` whose skills are scored for holding still and cruising; >= 1.
    :param still_starts: reset states each still-grid skill runs from; >= 1.
    :param seed: seeds the reset states, the warm-up and chained skills, the visited-state sample and
        the N_eff folds; an integer >= 0.
    :param latent_scale: ``z = latent_scale * a`` for an action ``a`` of the wrapper's box, for the
        warm-up, still-grid and chained skills (``SkillWrapper``'s default by default); > 0.
    :param cruise_targets: speeds (m/s, signed: + is to the right) of the cruise shares; each finite.
    :param cruise_skip: steps at the start of a skill the cruise share does not count; None: 49
        (``CRUISE_SKIP``) where the horizon is longer, else half the horizon; else >= 0.
    :param descriptor: where position, velocity and angle live in the observation; None: the env's own
        (:func:`~sb3_hlsl.envs.descriptor.env_descriptor`).
    :param sensitivity_states: at most this many states visited by the probe skills are used for the
        decoder sensitivity; >= 1.
    :param sensitivity_step: the half step in z of the decoder sensitivity's central difference; > 0.
    :param chains: episodes of chained random skills for ``chain_length``; 0: not measured.
    :param chain_steps: the step limit of those episodes (CartPole-mod's episode, 1000); >= 1.
    """

    n_points: int = 4
    n_starts: int = 40
    still_points: int = 9
    still_starts: int = 8
    seed: int = 0
    latent_scale: float = DEFAULT_LATENT_SCALE
    cruise_targets: Sequence[float] = field(default=(-1.0, 1.0))
    cruise_skip: int | None = None
    descriptor: EnvDescriptor | None = None
    sensitivity_states: int = 2048
    sensitivity_step: float = 0.1
    chains: int = 64
    chain_steps: int = CHAIN_STEPS

    def __post_init__(self) -> None:
        minimum = {"n_points": 1, "n_starts": 2, "still_points": 1, "still_starts": 1, "seed": 0,
                   "sensitivity_states": 1, "chains": 0, "chain_steps": 1}
        for name, low in minimum.items():
            object.__setattr__(self, name, _check_int(name, getattr(self, name), low))
        for name in ("latent_scale", "sensitivity_step"):
            object.__setattr__(self, name, _check_positive(name, getattr(self, name)))
        if self.cruise_skip is not None:
            object.__setattr__(self, "cruise_skip", _check_int("cruise_skip", self.cruise_skip, 0))
        targets = self.cruise_targets
        if isinstance(targets, str) or not isinstance(targets, Sequence | np.ndarray):
            raise ValueError(f"ProbeConfig.cruise_targets must be a sequence of speeds, got {targets!r}")
        values = []
        for target in targets:
            ok = not isinstance(target, bool) and isinstance(target, int | float | np.integer | np.floating)
            if not (ok and math.isfinite(target)):
                raise ValueError(f"ProbeConfig.cruise_targets must be finite speeds (m/s), got {targets!r}")
            values.append(float(target))
        object.__setattr__(self, "cruise_targets", tuple(values))
        if self.descriptor is not None and not isinstance(self.descriptor, EnvDescriptor):
            raise ValueError(f"ProbeConfig.descriptor must be an EnvDescriptor or None, got {self.descriptor!r}")


@dataclass(frozen=True)
class RepertoireMetrics:
    """The repertoire of one level, measured by :func:`repertoire_metrics`.

    :param level: the level measured.
    :param horizon: its horizon (steps of a skill that never fails).
    :param n_skills_probed: probe skills (the ``n_points ** latent_dim`` percentile grid, 16 by default).
    :param n_starts: random reset states each probe skill was run from.
    :param n_eff: distinguishable probe skills (:func:`n_eff`), in [1, n_skills_probed].
    :param n_eff_chance: its chance level (labels permuted).
    :param mu_var: per latent dim, the variance of the encoder's posterior mean over the probe rollouts.
    :param sigma_mean: per latent dim, the mean posterior sigma (1 = carries nothing).
    :param decoder_sensitivity: per latent dim, the mean |change of the action probabilities| per unit
        change of z along that dim, on states the probe skills visited (see :func:`repertoire_metrics`).
    :param survival_reset: share of probe rollouts from reset that did not fall within the horizon.
    :param survival_warm: the same from warm states (where a random skill of the level left the cart);
        None when the env cannot set its state or no warm-up survived.
    :param chain_length: mean episode length (primitive steps, at most ``chain_steps``) when uniformly
        random skills of the level are chained from reset, each from where the last left the cart
        (:func:`chained_episode_lengths`); None when the env cannot set its state.
    :param chain_steps: the episode limit of ``chain_length`` (:attr:`ProbeConfig.chain_steps`).
    :param consistency: within-skill SD of the travel / SD of the skills' mean travel (:func:`consistency`).
    :param travel_within_sd: mean over probe skills of the travel's SD across start states (m).
    :param travel_between_sd: SD of the probe skills' mean travel (m).
    :param travel_spread: SD of the travel over all probe rollouts from reset (m).
    :param hold_still_best: the best still-grid skill's mean hold-still share (falls count against it).
    :param cruise_best: per target speed (m/s), the best still-grid skill's mean cruise share.

    Fields that need a position, velocity or angle the env's descriptor does not declare are None.
    """

    level: int
    horizon: int
    n_skills_probed: int
    n_starts: int
    n_eff: float
    n_eff_chance: float
    mu_var: tuple[float, ...]
    sigma_mean: tuple[float, ...]
    decoder_sensitivity: tuple[float, ...]
    survival_reset: float
    survival_warm: float | None = None
    chain_length: float | None = None
    chain_steps: int | None = None
    consistency: float | None = None
    travel_within_sd: float | None = None
    travel_between_sd: float | None = None
    travel_spread: float | None = None
    hold_still_best: float | None = None
    cruise_best: Mapping[float, float] | None = None

    def to_dict(self) -> dict[str, float]:
        """Flat ``{name: float}`` for TensorBoard / metrics.json: ``mu_var_0``, ``cruise_+1.0``, ...; None left out.

        ``consistency`` may be ``inf`` (no skill's mean travel differs); ``json.dump`` writes it as ``Infinity``.
        """
        out: dict[str, float] = {}
        for name in ("level", "horizon", "n_skills_probed", "n_starts", "n_eff", "n_eff_chance"):
            out[name] = float(getattr(self, name))
        for name in ("mu_var", "sigma_mean", "decoder_sensitivity"):
            for d, value in enumerate(getattr(self, name)):
                out[f"{name}_{d}"] = float(value)
        for name in ("survival_reset", "survival_warm", "chain_length", "chain_steps", "consistency",
                     "travel_within_sd", "travel_between_sd", "travel_spread", "hold_still_best"):
            value = getattr(self, name)
            if value is not None:
                out[name] = float(value)
        for target, share in (self.cruise_best or {}).items():
            out[f"cruise_{float(target):+.1f}"] = float(share)
        return out


def _skill_action_probs(hierarchy: SkillHierarchy, level: int, obs: Tensor, z: Tensor) -> Tensor:
    """The action probabilities (S, A) of level-``level`` skills ``z`` (S, latent) in states ``obs`` (S, obs_dim).

    Every level picks its sub-skill in ``obs`` (as at the start of a skill), down to the primitive
    policy: what the skill does first in that state. On a box of actions: the mean actions (S, A).
    """
    code = z
    for lv in range(level, 1, -1):
        code = hierarchy.sub_skill(lv, obs, code)
    return hierarchy.primitive_policy(obs, code)


def _decoder_sensitivity(
    hierarchy: SkillHierarchy, level: int, obs: Tensor, z: Tensor, step: float
) -> tuple[float, ...]:
    """Per latent dim: mean over states and actions of ``|p(z + h e_d) - p(z - h e_d)| / (2 h)``."""
    values = []
    for d in range(hierarchy.latent_dim):
        shift = torch.zeros_like(z)
        shift[:, d] = step
        up = _skill_action_probs(hierarchy, level, obs, z + shift)  # (S, A)
        diff = up - _skill_action_probs(hierarchy, level, obs, z - shift)
        values.append(float(diff.abs().double().mean()) / (2.0 * step))
    return tuple(values)


def _column(observations: np.ndarray, dim: int | None) -> np.ndarray | None:
    return None if dim is None else observations[:, :, dim]


def _box_grid(points: int, latent_dim: int, latent_scale: float) -> np.ndarray:
    """``latent_scale * a`` for ``a`` on a ``points^latent_dim`` grid of the wrapper's Box(-1, 1): (M, latent)."""
    axis = np.linspace(-1.0, 1.0, points)
    axes = np.meshgrid(*([axis] * latent_dim), indexing="ij")
    return latent_scale * np.stack(axes, axis=-1).reshape(-1, latent_dim)


@torch.no_grad()
def probe_survival(
    hierarchy: SkillHierarchy,
    level: int,
    env: gym.Env | str | EnvFactory,
    n_points: int = 4,
    n_starts: int = 40,
    seed: int = 0,
) -> tuple[np.ndarray, int]:
    """Which of the probe grid's rollouts from reset survive the level's horizon: (K, n_starts) bool, env steps.

    The rows of :func:`repertoire_metrics`' probe alone: :func:`latent_grid`'s ``n_points^latent``
    codes, each from ``n_starts`` reset states of ``make_batch_env(env, K * n_starts, seed)``, argmax,
    so with the defaults ``survived.mean()`` is the report's ``survival_reset``. ``BestPhase(survival=True)``
    and ``experiments/skill_survival.py`` measure with it on other seeds.
    """
    grid = latent_grid(n_points, hierarchy.latent_dim)  # (K, latent)
    codes = torch.from_numpy(np.repeat(grid, n_starts, axis=0))  # (K * n_starts, latent): row r is code r // n_starts
    batch_env = make_batch_env(env, len(codes), seed, time_limit=False)
    try:
        batch, _ = rollout(hierarchy, level, codes, batch_env)
    finally:
        batch_env.close()
    assert batch.terminated is not None
    return ~batch.terminated.numpy().reshape(len(grid), n_starts), int(batch.n_steps)


@torch.no_grad()
def repertoire_metrics(
    hierarchy: SkillHierarchy,
    level: int,
    env_id: str | gym.Env | EnvFactory = "CartPole-mod",
    config: ProbeConfig | None = None,
) -> RepertoireMetrics:
    """Measure the repertoire of ``level``'s skills (:class:`RepertoireMetrics`), all rollouts in one batch env.

    Three skill sets run together from random reset states (argmax actions, the level's full horizon):

    * **probe**: the ``n_points ** latent_dim`` percentile grid (:func:`latent_grid`, 4 x 4), each from
      ``n_starts`` reset states. Gives ``survival_reset``, ``n_eff`` (on :func:`behaviour_features`, or
      generic per-dimension features where the env declares no position / velocity / angle),
      consistency and travel, the encoder's posteriors (:func:`grid_posteriors`: ``mu_var``,
      ``sigma_mean``) and the decoder sensitivity (finite difference of the skill's action probabilities
      in ``z``, see :func:`_skill_action_probs`, on up to ``sensitivity_states`` visited states,
      each with the skill that visited it).
    * **warm-up**: as many uniformly random skills of the level, ``z = latent_scale * U(-1, 1)^latent``
      (what ``SkillWrapper``'s uniform random policy picks). Where they did not fall, their final
      states are warm start states; the probe skills then run again from those (a second rollout on
      the same env, only the probe copies active) for ``survival_warm``.
    * **still grid**: ``z = latent_scale * a`` for ``a`` on a ``still_points^latent_dim`` grid of the
      wrapper's action box, each from ``still_starts`` reset states: the best skill's mean
      :func:`hold_still_share` and, per target speed, its mean :func:`cruise_share`, both over the
      full horizon so that a fall counts against a skill.

    Then ``chains`` episodes of chained skills run on a second batch env of that size: a new uniformly
    random skill every full horizon, each from where the last one ended, until the pole falls or
    ``chain_steps`` steps passed (``chain_length``).

    The env is built with ``make_batch_env(env_id, n, seed, time_limit=False)``: a skill's survival is
    about falling, and a 4-level horizon exceeds CartPole-mod's 1000-step limit. ``n_points``,
    ``n_starts``, ``sensitivity_states``, ``chains`` and the other sizes are fields of ``config``.

    :param hierarchy: the model.
    :param level: the level measured (1 .. ``hierarchy.n_levels``).
    :param env_id: the env (an id, a Gymnasium env or a factory).
    :param config: the probe's sizes, seed and options (:class:`ProbeConfig`); None: its defaults.
    """
    cfg = ProbeConfig() if config is None else config
    if not isinstance(cfg, ProbeConfig):
        raise TypeError(f"config must be a ProbeConfig or None, got {type(cfg).__name__}")
    hierarchy.config.check_level(level)
    n_points, n_starts, seed, latent_scale = cfg.n_points, cfg.n_starts, cfg.seed, cfg.latent_scale
    still_points, still_starts = cfg.still_points, cfg.still_starts
    horizon = hierarchy.horizon(level)
    latent = hierarchy.latent_dim
    rng = np.random.default_rng(seed)

    probe = latent_grid(n_points, latent).astype(np.float64)  # (K, latent)
    n_skills = probe.shape[0]
    labels = np.repeat(np.arange(n_skills), n_starts)  # (P,): row r is skill r // n_starts
    n_probe = n_skills * n_starts
    warm_codes = latent_scale * rng.uniform(-1.0, 1.0, size=(n_probe, latent))  # (P, latent)
    still = _box_grid(still_points, latent, latent_scale)  # (M, latent)
    n_still = still.shape[0] * still_starts
    codes = np.concatenate([np.repeat(probe, n_starts, axis=0), warm_codes, np.repeat(still, still_starts, axis=0)])
    skills = torch.from_numpy(codes.astype(np.float32))  # (P + P + M * still_starts, latent)
    probe_rows = np.arange(n_probe)
    warm_rows = n_probe + probe_rows
    still_rows = 2 * n_probe + np.arange(n_still)

    env = make_batch_env(env_id, skills.shape[0], seed, time_limit=False)
    try:
        facts = env_descriptor(env) if cfg.descriptor is None else cfg.descriptor
        batch, _ = rollout(hierarchy, level, skills, env)
        survival_warm = _warm_survival(hierarchy, level, skills, env, batch, probe_rows, warm_rows, rng)
    finally:
        env.close()
    chain_length = _chain_length(hierarchy, level, env_id, cfg.chains, cfg.chain_steps, latent_scale, seed + 1, rng)

    assert batch.terminated is not None
    fell = batch.terminated.numpy()
    lengths = batch.lengths.numpy()
    observations = batch.observations.numpy().astype(np.float64)  # (B, T, obs_dim)
    x, x_dot, theta, height = (
        _column(observations, d) for d in (facts.position_dim, facts.velocity_dim, facts.angle_dim, facts.height_dim)
    )

    # N_eff on the probe rollouts' behaviour
    p_obs, p_len = observations[probe_rows], lengths[probe_rows]
    if x is not None and x_dot is not None and theta is not None:
        features = behaviour_features(x[probe_rows], x_dot[probe_rows], theta[probe_rows], p_len, horizon)
    elif x is not None and x_dot is not None and height is not None:
        lateral_dims = [d for d in facts.behaviour_dims if d != facts.position_dim]  # y, on a plane
        lateral = observations[probe_rows, :, lateral_dims[0]] if len(lateral_dims) == 1 else None
        features = locomotion_features(x[probe_rows], x_dot[probe_rows], height[probe_rows], p_len, horizon, lateral)
    else:
        features = generic_features(p_obs, p_len, horizon)
    value, chance = n_eff(features, labels, seed=seed)

    # the encoder's and the decoder's use of each latent dimension
    probe_batch = batch.select(probe_rows)
    mu, logvar = grid_posteriors(hierarchy, level, probe_batch)
    usage = dimension_usage(mu, logvar)
    visited = np.argwhere(probe_batch.valid_mask().numpy())  # (n_visited, 2): (row, step)
    if len(visited) > cfg.sensitivity_states:
        visited = visited[np.sort(rng.choice(len(visited), cfg.sensitivity_states, replace=False))]
    row, step = torch.from_numpy(visited[:, 0]), torch.from_numpy(visited[:, 1])
    states = probe_batch.observations[row, step]  # (S, obs_dim)
    state_codes = skills[row]  # (S, latent): the probe skill that visited the state (probe rows come first)
    sensitivity = _decoder_sensitivity(hierarchy, level, states, state_codes, cfg.sensitivity_step)

    travel_fields: dict[str, float | None] = {}
    if x is not None:
        travel = x[probe_rows, p_len - 1] - x[probe_rows, 0]  # (P,): as behaviour_features' column 0
        ratio, within, between = consistency(travel, labels)
        travel_fields = {"consistency": ratio, "travel_within_sd": within, "travel_between_sd": between,
                         "travel_spread": float(np.std(travel))}

    hold_best: float | None = None
    cruise_best: dict[float, float] | None = None
    s_len = lengths[still_rows]
    per_skill = (still.shape[0], still_starts)
    if x_dot is not None and theta is not None:
        share = hold_still_share(x_dot[still_rows], theta[still_rows], s_len, horizon=horizon)
        hold_best = float(share.reshape(per_skill).mean(axis=1).max())
    if x_dot is not None:
        skip = cfg.cruise_skip
        if skip is None:
            skip = CRUISE_SKIP if horizon > CRUISE_SKIP else horizon // 2
        cruise_best = {}
        for target in cfg.cruise_targets:
            share = cruise_share(x_dot[still_rows], s_len, float(target), skip=skip, horizon=horizon)
            cruise_best[float(target)] = float(share.reshape(per_skill).mean(axis=1).max())

    return RepertoireMetrics(
        level=int(level),
        horizon=int(horizon),
        n_skills_probed=int(n_skills),
        n_starts=int(n_starts),
        n_eff=value,
        n_eff_chance=chance,
        mu_var=tuple(float(v) for v in usage["mu_var"]),
        sigma_mean=tuple(float(v) for v in usage["sigma_mean"]),
        decoder_sensitivity=sensitivity,
        survival_reset=float(np.mean(~fell[probe_rows])),
        survival_warm=survival_warm,
        chain_length=chain_length,
        chain_steps=int(cfg.chain_steps) if chain_length is not None else None,
        hold_still_best=hold_best,
        cruise_best=cruise_best,
        **travel_fields,  # type: ignore[arg-type]
    )



def _warm_survival(
    hierarchy: SkillHierarchy,
    level: int,
    skills: Tensor,
    env: BatchEnv,
    batch: TrajectoryBatch,
    probe_rows: np.ndarray,
    warm_rows: np.ndarray,
    rng: np.random.Generator,
) -> float | None:
    """Share of probe rollouts that survive from where the warm-up skills left the cart (None if unmeasurable).

    Each probe copy starts from the final state of a warm-up that did not fall, dealt at random
    (every survivor used about equally often). Only the probe copies run (``active``).
    """
    if batch.final_states is None or batch.terminated is None:
        return None  # the env cannot report (so not set) its state
    survivors = warm_rows[~batch.terminated.numpy()[warm_rows]]
    if len(survivors) == 0:
        return None
    starts = np.zeros_like(batch.final_states)
    starts[probe_rows] = batch.final_states[survivors[rng.permutation(len(probe_rows)) % len(survivors)]]
    probe_mask = np.zeros(len(starts), dtype=bool)
    probe_mask[probe_rows] = True
    warm, _ = rollout(hierarchy, level, skills, env, start_states=starts, start_mask=probe_mask, active=probe_mask)
    assert warm.terminated is not None
    return float(np.mean(~warm.terminated.numpy()[probe_rows]))


def _chain_length(
    hierarchy: SkillHierarchy,
    level: int,
    env_id: str | gym.Env | EnvFactory,
    chains: int,
    chain_steps: int,
    latent_scale: float,
    env_seed: int,
    rng: np.random.Generator,
) -> float | None:
    """Mean episode length of ``chains`` chains of uniformly random level skills (None if unmeasurable).

    One rollout per link, only the chains still standing active; each link continues the copies
    where the chain's last link left them (``continue_mask``: no state access needed), as
    ``SkillWrapper`` hands a new skill the current state.
    """
    if chains < 1:
        return None
    horizon = hierarchy.horizon(level)
    n_links = -(-chain_steps // horizon)  # ceil
    env = make_batch_env(env_id, chains, env_seed, time_limit=False)
    lengths = np.zeros((chains, n_links), dtype=np.int64)
    fell = np.zeros((chains, n_links), dtype=bool)
    try:
        standing = np.ones(chains, dtype=bool)
        for link in range(n_links):
            codes = torch.from_numpy((latent_scale * rng.uniform(-1.0, 1.0, (chains, hierarchy.latent_dim)))
                                     .astype(np.float32))
            # link 0 from reset; then the standing chains go on where they are (no state written)
            batch, _ = rollout(hierarchy, level, codes, env, continue_mask=None if link == 0 else standing,
                               active=standing)
            assert batch.terminated is not None
            lengths[:, link] = np.where(standing, batch.lengths.numpy(), 0)
            fell[:, link] = standing & batch.terminated.numpy()
            standing &= ~fell[:, link]
            if not standing.any():
                break
    finally:
        env.close()
    return float(chained_episode_lengths(lengths, fell, chain_steps).mean())

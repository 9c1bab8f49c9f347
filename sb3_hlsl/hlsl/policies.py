"""HLSLPolicy: the SB3 policy that owns the skill hierarchy and acts with a stack of skills.

Acting is hierarchical and stateful: a level-L skill re-selects its sub-skill every N_L steps,
so, like sb3-contrib's recurrent policies, ``predict`` carries a state: per env the code of every
level in force and the steps since the top skill started. The state is a pair of NumPy arrays
``(codes (n_envs, L, latent), steps (n_envs,))``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from torch import Tensor

from sb3_hlsl.model.actions import ActionSpec
from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.model.hierarchy import SkillHierarchy
from sb3_hlsl.model.skill_stack import SkillStack

SkillState = tuple[np.ndarray, np.ndarray]


class HLSLPolicy(BasePolicy):
    """Policy wrapper around :class:`SkillHierarchy`.

    :param observation_space: a flat ``Box``.
    :param action_space: a ``Discrete``.
    :param lr_schedule: unused (HLSL's optimisers live in its trainer); accepted for SB3's API.
    :param obs_indices: observation dimensions the networks see (the env's ``network_obs_indices``).
    :param hierarchy_config: keyword arguments of :class:`HierarchyConfig`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Any = None,
        obs_indices: tuple[int, ...] | None = None,
        hierarchy_config: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        kwargs.pop("normalize_images", None)
        super().__init__(observation_space, action_space, normalize_images=False)
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(f"HLSLPolicy needs a flat Box observation space, got {observation_space}")
        self.obs_indices = None if obs_indices is None else tuple(int(i) for i in obs_indices)
        self.hierarchy_config = dict(hierarchy_config or {})
        self.hierarchy = SkillHierarchy(
            int(observation_space.shape[0]),
            ActionSpec.from_space(action_space),
            self.obs_indices,
            HierarchyConfig(**self.hierarchy_config),
        )
        self.prior_rng = np.random.default_rng()  # HLSL seeds it with the model's seed (seed_prior)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "obs_indices": self.obs_indices,
            "hierarchy_config": self.hierarchy_config,
        }

    @property
    def n_levels(self) -> int:
        return self.hierarchy.n_levels

    def _predict(self, observation: Tensor, deterministic: bool = True) -> Tensor:  # type: ignore[override]
        """Stateless fallback: the prior-mean skill of the top level at its first step."""
        level = self.n_levels
        stack = SkillStack(self.hierarchy, level, torch.zeros(observation.shape[0], self.hierarchy.latent_dim))
        return stack.act(observation.float(), deterministic)[0]

    def seed_prior(self, seed: int | None) -> None:
        """Seed the generator of the prior draws of :meth:`predict` (``skill=None``); None: fresh entropy."""
        self.prior_rng = np.random.default_rng(seed)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: SkillState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        skill: np.ndarray | None = None,
        level: int | None = None,
    ) -> tuple[np.ndarray, SkillState]:
        """Primitive actions of a level-``level`` skill per env, and the new skill state.

        :param observation: one observation ``(obs_dim,)`` or a batch ``(n_envs, obs_dim)``.
        :param state: the state returned by the previous call (None at the start).
        :param episode_start: ``(n_envs,)`` bools; where True the skill stack restarts.
        :param deterministic: argmax actions (as in training rollouts) or sampled ones.
        :param skill: the top-level code(s) to run, ``(latent,)`` or ``(n_envs, latent)``; None draws a
            new skill from the prior N(0, I) at every episode start, from :attr:`prior_rng` (seeded
            by the model's ``seed``, so a seeded model's prior skills are reproducible).
        :param level: the level of the top skill (default: the highest level).
        """
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError("predict got an (obs, info) tuple: pass only the observation returned by env.reset()")
        level = self.n_levels if level is None else level
        self.hierarchy.config.check_level(level)
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        if single:
            obs = obs[None]
        if obs.ndim != 2 or obs.shape[1] != self.hierarchy.obs_dim:
            raise ValueError(
                f"observation must have shape ({self.hierarchy.obs_dim},) or (n_envs, {self.hierarchy.obs_dim}), "
                f"got {np.shape(observation)}"  # type: ignore[arg-type]
            )
        if not np.isfinite(obs).all():
            bad = sorted({int(i) for i in np.argwhere(~np.isfinite(obs))[:, 0]})
            raise ValueError(
                f"observation contains NaN or inf (env rows {bad}): {obs[bad[0]]}; the skills are only defined on "
                "finite states, so check the env (or its wrappers) that produced it"
            )
        n_envs, latent = obs.shape[0], self.hierarchy.latent_dim
        skills = None if skill is None else self._check_skill(skill, n_envs)
        if state is None:
            codes = np.zeros((n_envs, level, latent), dtype=np.float32)
            steps = np.zeros(n_envs, dtype=np.int64)
            restart = np.ones(n_envs, dtype=bool)
        else:
            codes, steps = (np.array(s) for s in state)
            if codes.shape != (n_envs, level, latent) or steps.shape != (n_envs,):
                raise ValueError(
                    f"state does not match a level-{level} skill for {n_envs} envs: expected codes "
                    f"{(n_envs, level, latent)} and steps {(n_envs,)}, got {codes.shape} and {steps.shape} "
                    "(pass state=None to start fresh)"
                )
            restart = np.zeros(n_envs, dtype=bool)
        if episode_start is not None:
            restart |= np.asarray(episode_start, dtype=bool).reshape(n_envs)
        if restart.any():
            steps[restart] = 0
            fresh = self.prior_rng.standard_normal((int(restart.sum()), latent)).astype(np.float32)
            codes[restart, level - 1] = fresh
        if skills is not None:
            codes[:, level - 1] = skills
        self.set_training_mode(False)
        with torch.no_grad():
            stack = SkillStack(self.hierarchy, level, torch.from_numpy(codes[:, level - 1].copy()))
            stack.load_state(torch.from_numpy(codes), torch.from_numpy(steps))
            actions = self.hierarchy.actions.to_env(stack.act(torch.from_numpy(obs), deterministic)[0].numpy())
            new_codes, new_steps = stack.state()
        new_state = (new_codes.numpy(), new_steps.numpy())
        return (actions[0] if single else actions), new_state

    def _check_skill(self, skill: np.ndarray, n_envs: int) -> np.ndarray:
        z = np.asarray(skill, dtype=np.float32)
        latent = self.hierarchy.latent_dim
        if z.shape == (latent,):
            z = np.broadcast_to(z, (n_envs, latent))
        if z.shape != (n_envs, latent):
            raise ValueError(f"skill must have shape ({latent},) or ({n_envs}, {latent}), got {np.shape(skill)}")
        if not np.isfinite(z).all():
            raise ValueError("skill contains NaN or inf")
        return z

"""The stack of skills a hierarchy acts with: per-copy codes of every level and the steps since the top began.

A level-L skill z_L re-selects its sub-skill z_{L-1} = f_L(s_t, z_L) from the CURRENT state every
``sub_skill_period(L)`` steps, down to the primitive policy that acts every step.
:class:`SkillStack` holds those codes and step counters for B copies. Everything that acts with
skills goes through it: the training rollouts (:func:`~sb3_hlsl.sampling.rollout.rollout`),
``HLSL.predict``, ``SkillWrapper`` and the planner's candidates, so sampling in training and acting
after it are the same code.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sb3_hlsl.model.hierarchy import SkillHierarchy

__all__ = ["SkillStack"]


class SkillStack:
    """Per-copy codes z_L .. z_1 and steps since the top skill started, for B copies.

    :param hierarchy: the model whose decoders pick sub-skills.
    :param level: the level of the top skill.
    :param skills: (B, latent) top-level codes.
    :param replace_prob: (B,) probability that a top-level sub-skill choice is replaced by N(0, I).
    :param generator: torch generator for those draws and for sampled actions (None: torch's global one).
    """

    def __init__(
        self,
        hierarchy: SkillHierarchy,
        level: int,
        skills: Tensor,
        replace_prob: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        hierarchy.config.check_level(level)
        self.hierarchy = hierarchy
        self.level = level
        b = skills.shape[0]
        # codes[l] is the level-l code in force, (B, latent); codes[0] is unused.
        self.codes: list[Tensor] = [skills.new_zeros(b, hierarchy.latent_dim) for _ in range(level + 1)]
        self.codes[level] = skills.clone()
        self.steps = torch.zeros(b, dtype=torch.long)
        self.replace_prob = replace_prob
        self.generator = generator
        self.periods = {lv: hierarchy.sub_skill_period(lv) for lv in range(2, level + 1)}

    @property
    def batch_size(self) -> int:
        return int(self.steps.shape[0])

    def primitive_code(self, obs: Tensor) -> Tensor:
        """Re-select the sub-skills that are due in ``obs`` (B, obs_dim); return z_1 (B, latent)."""
        for lv in range(self.level, 1, -1):
            due = self.steps % self.periods[lv] == 0  # (B,)
            if not bool(due.any()):
                continue
            new = self.hierarchy.sub_skill(lv, obs, self.codes[lv])
            if lv == self.level and self.replace_prob is not None:
                draw = torch.rand(self.batch_size, generator=self.generator) < self.replace_prob
                noise = torch.randn(new.shape, generator=self.generator)
                new = torch.where((due & draw).unsqueeze(1), noise, new)
            self.codes[lv - 1] = torch.where(due.unsqueeze(1), new, self.codes[lv - 1])
        return self.codes[1]

    def act(self, obs: Tensor, deterministic: bool = True, code: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """One primitive step of every copy: ``(actions (B,), probs (B, n_actions))``, then advance.

        Rollouts, ``HLSL.predict`` and ``SkillWrapper`` all act through here, so training data and
        acting after training cannot drift apart: the softmax, then argmax (ties -> the lowest
        action) or a draw from ``generator``. On a box of actions: ``(actions (B, A), means (B, A))``
        in normalised units, the action being the mean or a Gaussian draw clipped to [-1, 1]
        (``ActionSpec.to_env`` turns it into the env's units).

        :param obs: (B, obs_dim) full observations.
        :param deterministic: argmax actions, or sampled ones.
        :param code: (B, latent) level-1 code to use instead of the stack's (a level-1 rollout that
            follows a per-step code schedule).
        """
        z1 = self.primitive_code(obs) if code is None else code
        if self.hierarchy.continuous:
            mean = self.hierarchy.primitive_logits(obs, z1)  # (B, A) in [-1, 1]
            if deterministic:
                actions = mean
            else:
                std = torch.exp(self.hierarchy.primitive_log_std())
                noise = torch.randn(mean.shape, generator=self.generator)
                actions = torch.clamp(mean + std * noise, -1.0, 1.0)
            self.advance()
            return actions, mean
        probs = torch.softmax(self.hierarchy.primitive_logits(obs, z1), dim=-1)  # (B, A)
        if deterministic:
            actions = probs.argmax(dim=-1)
        else:
            actions = torch.multinomial(probs, 1, generator=self.generator).squeeze(1)
        self.advance()
        return actions, probs

    def advance(self) -> None:
        self.steps += 1

    def state(self) -> tuple[Tensor, Tensor]:
        """(codes (B, level, latent) for levels 1..level, steps (B,)): what ``predict`` carries."""
        return torch.stack(self.codes[1:], dim=1), self.steps.clone()

    def load_state(self, codes: Tensor, steps: Tensor) -> None:
        for lv in range(1, self.level + 1):
            self.codes[lv] = codes[:, lv - 1].clone()
        self.steps = steps.clone().long()

"""Decoders: the skill policies pi_L (docs/algorithm.md, section 2).

Every level's decoder is the same MLP on (kept observation dims, z); only the head differs. The
primitive head is a categorical policy over the env's discrete actions, or on a box a Gaussian whose
mean is bounded by ``tanh`` (normalised units, :mod:`sb3_hlsl.model.actions`). A higher level's head outputs the
code of the level below, bounded as ``code_scale * tanh(.)`` so a skill can only pick sub-skills
where the level below was trained (the prior's bulk).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

#: bounds of the Gaussian primitive's standard deviation (normalised action units): a floor, so that
#: the likelihood of labels that are the policy's own means cannot grow without bound
LOG_STD_MIN, LOG_STD_MAX = math.log(0.05), math.log(1.0)
#: its initial value
INITIAL_STD = 0.3


def mlp_trunk(in_features: int, hidden: int, n_layers: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for k in range(n_layers):
        layers += [nn.Linear(in_features if k == 0 else hidden, hidden), nn.ReLU()]
    return nn.Sequential(*layers)


class PrimitiveDecoder(nn.Module):
    """pi_1(a | s, z_1): logits over the env's discrete actions."""

    def __init__(self, obs_features: int, latent_dim: int, hidden: int, n_layers: int, n_actions: int) -> None:
        super().__init__()
        self.trunk = mlp_trunk(obs_features + latent_dim, hidden, n_layers)
        self.head = nn.Linear(hidden, n_actions)

    def forward(self, obs: Tensor, z: Tensor) -> Tensor:
        """``obs``: (..., F) kept dims; ``z``: (..., latent). Returns logits (..., n_actions)."""
        return self.head(self.trunk(torch.cat((obs, z), dim=-1)))


class GaussianPrimitiveDecoder(nn.Module):
    """pi_1(u | s, z_1) on a box: N(tanh(head(s, z)), std^2) per dimension, in normalised units [-1, 1].

    The mean is the deterministic action (``tanh`` keeps it inside the box, as the code heads keep
    sub-skills inside the prior's bulk); the standard deviation is one learned value per action
    dimension, independent of the state (as SB3's Gaussian policies), squashed into
    [``LOG_STD_MIN``, ``LOG_STD_MAX``].
    """

    def __init__(self, obs_features: int, latent_dim: int, hidden: int, n_layers: int, action_dim: int) -> None:
        super().__init__()
        self.trunk = mlp_trunk(obs_features + latent_dim, hidden, n_layers)
        self.head = nn.Linear(hidden, action_dim)
        share = (math.log(INITIAL_STD) - LOG_STD_MIN) / (LOG_STD_MAX - LOG_STD_MIN)
        self.log_std_logit = nn.Parameter(torch.full((action_dim,), math.log(share / (1.0 - share))))

    def forward(self, obs: Tensor, z: Tensor) -> Tensor:
        """``obs``: (..., F) kept dims; ``z``: (..., latent). Returns the mean action (..., A) in [-1, 1]."""
        return torch.tanh(self.head(self.trunk(torch.cat((obs, z), dim=-1))))

    def log_std(self) -> Tensor:
        """(A,) log standard deviation, in [LOG_STD_MIN, LOG_STD_MAX]."""
        return LOG_STD_MIN + (LOG_STD_MAX - LOG_STD_MIN) * torch.sigmoid(self.log_std_logit)


class CodeDecoder(nn.Module):
    """f_L(s, z_L) -> z_{L-1} = code_scale * tanh(linear): the sub-skill a level-L skill picks in s."""

    def __init__(self, obs_features: int, latent_dim: int, hidden: int, n_layers: int, code_scale: float) -> None:
        super().__init__()
        self.code_scale = code_scale
        self.trunk = mlp_trunk(obs_features + latent_dim, hidden, n_layers)
        self.head = nn.Linear(hidden, latent_dim)

    def forward(self, obs: Tensor, z: Tensor) -> Tensor:
        """``obs``: (..., F) kept dims; ``z``: (..., latent). Returns the sub-skill code (..., latent)."""
        return self.code_scale * torch.tanh(self.head(self.trunk(torch.cat((obs, z), dim=-1))))

"""Encoders q_L(z | trajectory) of every level (docs/algorithm.md, section 2).

Level 1 summarises 20 (observation, one-hot action) pairs. A level-L encoder (L >= 2) is a
pyramid: the bottom LSTM of level 2 summarises each 7-step chunk (one level-1 code's period), the
bottom LSTM of level 3 summarises each group of 7 chunk summaries (one level-2 code's period), and
so on up to level L's own bottom; level L's top LSTM then reads its 10 period summaries. Bottoms of
the levels below are shared and frozen while level L trains, so level L reads the trajectory
through the same features its sub-skills were trained with.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sb3_hlsl.model.lstm import BiLayerNormLSTM


class GaussianHead(nn.Module):
    """Two separate linear maps from a summary to the posterior mean and log-variance."""

    def __init__(self, in_features: int, latent_dim: int) -> None:
        super().__init__()
        self.mu = nn.Linear(in_features, latent_dim)
        self.logvar = nn.Linear(in_features, latent_dim)

    def forward(self, summary: Tensor) -> tuple[Tensor, Tensor]:
        return self.mu(summary), self.logvar(summary)


class PrimitiveEncoder(nn.Module):
    """q_1(z | 20 pairs): Bi-LSTM over (kept observation dims, action) items.

    A discrete action enters one-hot; a continuous one as its normalised vector in [-1, 1]^A.
    """

    def __init__(
        self, obs_features: int, n_actions: int, hidden: int, latent_dim: int, continuous: bool = False
    ) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.continuous = continuous
        self.lstm = BiLayerNormLSTM(obs_features + n_actions, hidden)
        self.head = GaussianHead(self.lstm.output_size, latent_dim)

    def forward(self, obs: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """``obs``: (B, P, obs_features) kept dims; ``actions``: (B, P) long or (B, P, A) float.

        Returns mu, logvar (B, latent).
        """
        if self.continuous:
            items = actions.to(obs.dtype)
        else:
            items = nn.functional.one_hot(actions, self.n_actions).to(obs.dtype)
        return self.head(self.lstm(torch.cat((obs, items), dim=-1)))


class LevelEncoderParts(nn.Module):
    """The encoder parameters a level L >= 2 owns: its bottom LSTM, its top LSTM and its heads.

    ``bottom`` summarises one period of this level's sub-skill; level L+1 and higher reuse it.
    ``top`` and ``head`` are used only by level L itself.
    """

    def __init__(self, bottom_input: int, hidden: int, latent_dim: int) -> None:
        super().__init__()
        self.bottom = BiLayerNormLSTM(bottom_input, hidden)
        self.top = BiLayerNormLSTM(self.bottom.output_size, hidden)
        self.head = GaussianHead(self.top.output_size, latent_dim)


def item_counts(lengths: Tensor, n_groups: int, group_steps: int, item_steps: int) -> Tensor:
    """Valid items per group: (B, n_groups) long.

    A trajectory of ``lengths[b]`` valid steps is cut into ``n_groups`` groups of ``group_steps``
    steps, each made of items of ``item_steps`` steps; an item counts if it holds at least one valid
    step. Fully padded groups get 0 (their summaries are excluded by the level above).
    """
    starts = torch.arange(n_groups, device=lengths.device) * group_steps  # (G,)
    valid_steps = (lengths.unsqueeze(1) - starts).clamp(0, group_steps)  # (B, G)
    return torch.div(valid_steps + item_steps - 1, item_steps, rounding_mode="floor")


def encode_stages(
    parts: list[LevelEncoderParts], items: Tensor, lengths: Tensor, chunk_length: int, item_steps: int = 1
) -> tuple[Tensor, int]:
    """Run the bottoms of ``parts`` in turn: ``items`` (B, n_items, F) -> ((B, n_groups, 2H), steps per group).

    Each stage groups ``chunk_length`` items of ``item_steps`` steps into one summary.
    """
    b, n_items, _ = items.shape
    t = n_items * item_steps
    for part in parts:
        group_steps = item_steps * chunk_length
        n_groups = t // group_steps
        counts = item_counts(lengths, n_groups, group_steps, item_steps)  # (B, G)
        seqs = items.reshape(b * n_groups, chunk_length, items.shape[-1])  # (B*G, chunk, F)
        items = part.bottom(seqs, counts.reshape(-1)).view(b, n_groups, -1)  # (B, G, 2H)
        item_steps = group_steps
    return items, item_steps


def encode_level(
    parts: list[LevelEncoderParts],
    obs: Tensor,
    lengths: Tensor,
    chunk_length: int,
    lower_features: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Run the encoder pyramid of level L = len(parts) + 1.

    :param parts: encoder parts of levels 2..L (index 0 is level 2).
    :param obs: (B, T, F) kept observation features, T = n_chunks * chunk_length**(L-1).
    :param lengths: (B,) valid steps per trajectory, in [1, T].
    :param lower_features: the output of the lower levels' bottoms (parts 2..L-1) for these
        trajectories, if already computed (:func:`encode_stages`); only level L's own parts run then.
    :returns: mu, logvar of q_L, (B, latent) each.
    """
    t = obs.shape[1]
    if lower_features is None:
        items, item_steps = encode_stages(parts, obs, lengths, chunk_length)
    else:
        lower_steps = chunk_length ** (len(parts) - 1)
        if lower_features.shape[:2] != (obs.shape[0], t // lower_steps):
            raise ValueError(
                f"lower_features {tuple(lower_features.shape)} do not fit {obs.shape[0]} trajectories of {t} steps"
            )
        items, item_steps = encode_stages(parts[-1:], lower_features, lengths, chunk_length, lower_steps)
    top = parts[-1]
    top_counts = item_counts(lengths, 1, t, item_steps).squeeze(1)  # (B,)
    return top.head(top.top(items, top_counts))

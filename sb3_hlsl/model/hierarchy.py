"""SkillHierarchy: all levels of the hierarchical VAE in one module (docs/algorithm.md, section 2).

Levels are data, not code: level 1 has a primitive encoder and a categorical policy; every level
L >= 2 has encoder parts (bottom, top, heads) and a code decoder f_L. Encoding, teacher-forced
decoding and sub-skill selection are written once for any level.

Observations handed to this module are FULL env observations; the module keeps only the
dimensions in ``obs_indices`` (the env's description says which: CartPole-mod drops x).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import torch
from torch import Tensor, nn

from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.model.decoders import CodeDecoder, PrimitiveDecoder
from sb3_hlsl.model.encoders import LevelEncoderParts, PrimitiveEncoder, encode_level, encode_stages


class PrimitiveLevel(nn.Module):
    """Level 1: q_1 over (s, a) pairs and the categorical skill policy pi_1(a | s, z_1)."""

    def __init__(self, obs_features: int, n_actions: int, config: HierarchyConfig) -> None:
        super().__init__()
        self.encoder = PrimitiveEncoder(obs_features, n_actions, config.encoder_hidden, config.latent_dim)
        self.decoder = PrimitiveDecoder(
            obs_features, config.latent_dim, config.decoder_hidden, config.decoder_layers, n_actions
        )


class HigherLevel(nn.Module):
    """Level L >= 2: encoder parts and the code decoder f_L(s, z_L) -> z_{L-1}."""

    def __init__(self, level: int, obs_features: int, config: HierarchyConfig) -> None:
        super().__init__()
        bottom_input = obs_features if level == 2 else 2 * config.encoder_hidden
        self.encoder = LevelEncoderParts(bottom_input, config.encoder_hidden, config.latent_dim)
        self.decoder = CodeDecoder(
            obs_features, config.latent_dim, config.decoder_hidden, config.decoder_layers, config.code_scale
        )


class SkillHierarchy(nn.Module):
    """The levels Z_1 .. Z_L of skills, their encoders q_l and decoders (skill policies) pi_l.

    :param obs_dim: size of the env's (flat Box) observation.
    :param n_actions: number of discrete actions.
    :param obs_indices: observation dimensions the networks see (the env's ``network_obs_indices``).
    :param config: architecture sizes (paper values by default).
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        obs_indices: Sequence[int] | None = None,
        config: HierarchyConfig | None = None,
    ) -> None:
        super().__init__()
        self.config = config or HierarchyConfig()
        indices = tuple(range(obs_dim)) if obs_indices is None else tuple(int(i) for i in obs_indices)
        if not indices or any(not 0 <= i < obs_dim for i in indices):
            raise ValueError(f"obs_indices {indices} must be a non-empty subset of range({obs_dim})")
        if n_actions < 2:
            raise ValueError(f"a skill policy needs at least 2 discrete actions, got {n_actions}")
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.obs_indices = indices
        self.register_buffer("_obs_index", torch.tensor(indices, dtype=torch.long), persistent=False)
        features = len(indices)
        levels: list[nn.Module] = [PrimitiveLevel(features, n_actions, self.config)]
        levels += [HigherLevel(level, features, self.config) for level in range(2, self.config.n_levels + 1)]
        self.levels = nn.ModuleList(levels)

    # ------------------------------------------------------------------ structure
    @property
    def n_levels(self) -> int:
        return self.config.n_levels

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    def horizon(self, level: int) -> int:
        return self.config.horizon(level)

    def sub_skill_period(self, level: int) -> int:
        return self.config.sub_skill_period(level)

    def level_module(self, level: int) -> nn.Module:
        self.config.check_level(level)
        return self.levels[level - 1]

    def level_parameters(self, level: int) -> Iterator[nn.Parameter]:
        """The parameters trained in a level-``level`` phase: that level's encoder parts and decoder.

        The bottoms of lower levels that its encoder reads through stay frozen (they belong to them).
        """
        return self.level_module(level).parameters()

    def keep(self, obs: Tensor) -> Tensor:
        """Select the observation dimensions the networks see: (..., obs_dim) -> (..., F)."""
        return obs.index_select(-1, self._obs_index)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ encoders
    def encode(
        self,
        level: int,
        obs: Tensor,
        actions: Tensor | None = None,
        lengths: Tensor | None = None,
        lower_features: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Posterior q_level(z | data): returns mu, logvar, each (B, latent).

        Level 1: ``obs`` (B, P, obs_dim) and ``actions`` (B, P) are the (s, a) pairs.
        Level >= 2: ``obs`` (B, horizon, obs_dim) padded trajectories with ``lengths`` (B,) valid steps;
        ``lower_features``: their :meth:`lower_encoder_features`, if computed already.
        """
        self.config.check_level(level)
        kept = self.keep(obs)
        if level == 1:
            if actions is None:
                raise ValueError("the primitive encoder needs the recorded actions")
            primitive = self.levels[0]
            assert isinstance(primitive, PrimitiveLevel)
            return primitive.encoder(kept, actions)
        expected = self.horizon(level)
        if obs.shape[1] != expected:
            raise ValueError(f"level-{level} trajectories must have {expected} steps, got {obs.shape[1]}")
        if lengths is None:
            lengths = torch.full((obs.shape[0],), expected, dtype=torch.long, device=obs.device)
        parts = [self._higher(lv).encoder for lv in range(2, level + 1)]
        return encode_level(parts, kept, lengths, self.config.chunk_length, lower_features)

    @torch.no_grad()
    def lower_encoder_features(self, level: int, obs: Tensor, lengths: Tensor, chunk: int = 512) -> Tensor | None:
        """What the lower levels' encoder bottoms make of level-``level`` trajectories: (B, G, 2H), or None.

        A level-L phase trains only level L's parameters, so these summaries (levels 2..L-1
        bottoms over each sub-skill period) stay the same for a trajectory through every epoch of a
        training call: computing them once, in large batches, saves most of the encoder's work at
        level 3 and above. None below level 3 (nothing frozen to reuse). ``chunk`` bounds memory.
        """
        self.config.check_level(level)
        if level < 3:
            return None
        parts = [self._higher(lv).encoder for lv in range(2, level)]
        kept = self.keep(obs)
        pieces = [
            encode_stages(parts, kept[i : i + chunk], lengths[i : i + chunk], self.config.chunk_length)[0]
            for i in range(0, obs.shape[0], chunk)
        ]
        return torch.cat(pieces)

    # ------------------------------------------------------------------ decoders
    def primitive_logits(self, obs: Tensor, z1: Tensor) -> Tensor:
        """pi_1 logits (..., n_actions) for full observations (..., obs_dim) and level-1 codes (..., latent)."""
        primitive = self.levels[0]
        assert isinstance(primitive, PrimitiveLevel)
        return primitive.decoder(self.keep(obs), z1)

    def sub_skill(self, level: int, obs: Tensor, z: Tensor) -> Tensor:
        """f_level(s, z_level): the level-(level-1) code a level-``level`` skill selects in ``obs``."""
        if level < 2:
            raise ValueError("level-1 skills have no sub-skill")
        return self._higher(level).decoder(self.keep(obs), z)

    def _higher(self, level: int) -> HigherLevel:
        module = self.level_module(level)
        assert isinstance(module, HigherLevel)
        return module

    def step_codes(self, level: int, obs: Tensor, z: Tensor) -> Tensor:
        """Teacher forcing: the level-1 code in force at every step of level-``level`` trajectories.

        ``obs``: (B, T, obs_dim) with T a multiple of the level's sub-skill period; ``z``: (B, latent).
        Every period's sub-skill is chosen from the first state of that period, exactly as in a
        rollout, but all periods of all levels are computed at once. Returns (B, T, latent).
        """
        t = obs.shape[1]
        codes = z.unsqueeze(1)  # (B, 1, latent): one block covering the whole trajectory
        for lv in range(level, 1, -1):
            period = self.sub_skill_period(lv)
            n_blocks = t // period
            first = obs[:, ::period]  # (B, n_blocks, obs_dim): the state where each sub-skill starts
            codes = codes.repeat_interleave(n_blocks // codes.shape[1], dim=1)
            codes = self.sub_skill(lv, first, codes)  # (B, n_blocks, latent)
        return codes.repeat_interleave(t // codes.shape[1], dim=1)

    def action_log_probs(self, level: int, obs: Tensor, z: Tensor) -> Tensor:
        """Teacher-forced log pi(.|s_t) at every position, float64: (B, T, n_actions).

        Level 1: ``z`` (B, latent) is tiled over the P pairs. Level >= 2: codes per step from
        :meth:`step_codes`.
        """
        self.config.check_level(level)
        if level == 1:
            codes = z.unsqueeze(1).expand(-1, obs.shape[1], -1)
        else:
            codes = self.step_codes(level, obs, z)
        return torch.log_softmax(self.primitive_logits(obs, codes).double(), dim=-1)

    def log_probs(self, level: int, obs: Tensor, actions: Tensor, z: Tensor) -> Tensor:
        """Teacher-forced log pi(a_t | s_t) of the recorded ``actions`` (B, T): (B, T) float64.

        Padded positions are computed too (zero states, action 0); the loss masks them by length.
        """
        logp = self.action_log_probs(level, obs, z)
        return logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)

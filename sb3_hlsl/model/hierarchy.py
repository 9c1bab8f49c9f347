"""SkillHierarchy: all levels of the hierarchical VAE in one module (docs/algorithm.md, section 2).

Levels are data, not code: level 1 has a primitive encoder and a categorical policy (a Gaussian
one on a box of actions, :mod:`sb3_hlsl.model.actions`); every level
L >= 2 has encoder parts (bottom, top, heads) and a code decoder f_L. Encoding, teacher-forced
decoding and sub-skill selection are written once for any level.

Observations handed to this module are FULL env observations; the module keeps only the
dimensions in ``obs_indices`` (the env's description says which: CartPole-mod drops x).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import torch
from torch import Tensor, nn

from sb3_hlsl.model.actions import ActionSpec
from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.model.decoders import CodeDecoder, GaussianPrimitiveDecoder, PrimitiveDecoder
from sb3_hlsl.model.encoders import LevelEncoderParts, PrimitiveEncoder, encode_level, encode_stages


class PrimitiveLevel(nn.Module):
    """Level 1: q_1 over (s, a) pairs and the skill policy pi_1(a | s, z_1), categorical or Gaussian."""

    def __init__(self, obs_features: int, actions: ActionSpec, config: HierarchyConfig) -> None:
        super().__init__()
        self.encoder = PrimitiveEncoder(
            obs_features, actions.n, config.encoder_hidden, config.latent_dim, continuous=actions.continuous
        )
        decoder = GaussianPrimitiveDecoder if actions.continuous else PrimitiveDecoder
        self.decoder = decoder(obs_features, config.latent_dim, config.decoder_hidden, config.decoder_layers, actions.n)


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
    :param n_actions: the number of discrete actions, or an :class:`ActionSpec` (a box of actions).
    :param obs_indices: observation dimensions the networks see (the env's ``network_obs_indices``).
    :param config: architecture sizes (paper values by default).
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int | ActionSpec,
        obs_indices: Sequence[int] | None = None,
        config: HierarchyConfig | None = None,
    ) -> None:
        super().__init__()
        self.config = config or HierarchyConfig()
        indices = tuple(range(obs_dim)) if obs_indices is None else tuple(int(i) for i in obs_indices)
        if not indices or any(not 0 <= i < obs_dim for i in indices):
            raise ValueError(f"obs_indices {indices} must be a non-empty subset of range({obs_dim})")
        actions = n_actions if isinstance(n_actions, ActionSpec) else ActionSpec(int(n_actions))
        self.obs_dim = obs_dim
        self.actions = actions
        #: discrete: the number of actions; continuous: the box's dimensions
        self.n_actions = actions.n
        self.obs_indices = indices
        self.register_buffer("_obs_index", torch.tensor(indices, dtype=torch.long), persistent=False)
        features = len(indices)
        levels: list[nn.Module] = [PrimitiveLevel(features, actions, self.config)]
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

    def reinitialize_level(self, level: int, seed: int) -> None:
        """Give level ``level >= 2`` fresh initial weights, drawn from ``seed`` (the global torch RNG is untouched).

        The new weights are those a new hierarchy's level would get under ``torch.manual_seed(seed)``:
        a restart is a new draw of the level, independent of what it learnt.
        """
        self.config.check_level(level)
        if level < 2:
            raise ValueError("only levels >= 2 can be re-initialised (level 1 is what every level above composes)")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            fresh = HigherLevel(level, len(self.obs_indices), self.config)
        self.level_module(level).load_state_dict(fresh.state_dict())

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
    @property
    def continuous(self) -> bool:
        """Whether the primitive policy acts on a box (Gaussian) rather than discrete actions."""
        return self.actions.continuous

    def primitive_logits(self, obs: Tensor, z1: Tensor) -> Tensor:
        """pi_1's output for full observations (..., obs_dim) and level-1 codes (..., latent).

        Discrete: logits (..., n_actions). Continuous: the mean action (..., A) in normalised units.
        """
        primitive = self.levels[0]
        assert isinstance(primitive, PrimitiveLevel)
        return primitive.decoder(self.keep(obs), z1)

    def primitive_policy(self, obs: Tensor, z1: Tensor) -> Tensor:
        """What a rollout records of pi_1: action probabilities (..., n_actions), or the mean action (..., A)."""
        out = self.primitive_logits(obs, z1)
        return out if self.continuous else torch.softmax(out, dim=-1)

    def primitive_log_std(self) -> Tensor:
        """(A,) log standard deviation of the Gaussian primitive (continuous actions only)."""
        decoder = self.levels[0].decoder
        if not isinstance(decoder, GaussianPrimitiveDecoder):
            raise ValueError("the primitive policy is categorical: it has no standard deviation")
        return decoder.log_std()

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

    def _teacher_codes(self, level: int, obs: Tensor, z: Tensor) -> Tensor:
        """The level-1 code at every position: ``z`` tiled over the P pairs (level 1) or :meth:`step_codes`."""
        self.config.check_level(level)
        if level == 1:
            return z.unsqueeze(1).expand(-1, obs.shape[1], -1)
        return self.step_codes(level, obs, z)

    def action_log_probs(self, level: int, obs: Tensor, z: Tensor) -> Tensor:
        """Teacher-forced log pi(.|s_t) at every position, float64: (B, T, n_actions) (discrete actions).

        Level 1: ``z`` (B, latent) is tiled over the P pairs. Level >= 2: codes per step from
        :meth:`step_codes`.
        """
        if self.continuous:
            raise ValueError("a Gaussian primitive has densities, not a table of action probabilities")
        codes = self._teacher_codes(level, obs, z)
        return torch.log_softmax(self.primitive_logits(obs, codes).double(), dim=-1)

    def gaussian_log_probs(self, level: int, obs: Tensor, actions: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """Continuous actions: teacher-forced ``(log N(u_t; mean, std^2), kernel)``, both (B, T) float64.

        ``actions``: (B, T, A) normalised. ``kernel`` = exp(-0.5 * sum_d ((u - mean) / std)^2) is the
        density relative to its peak, in (0, 1]: the continuous stand-in for the probability of the
        recorded action in the tail (unlikelihood) term (docs/deviations.md, section 6).
        """
        mean = self.primitive_logits(obs, self._teacher_codes(level, obs, z)).double()  # (B, T, A)
        log_std = self.primitive_log_std().double()  # (A,)
        scaled = (actions.double() - mean) * torch.exp(-log_std)  # (B, T, A)
        squared = (scaled * scaled).sum(-1)  # (B, T)
        log_prob = -0.5 * squared - log_std.sum() - 0.5 * mean.shape[-1] * math.log(2.0 * math.pi)
        return log_prob, torch.exp(-0.5 * squared)

    def log_probs(self, level: int, obs: Tensor, actions: Tensor, z: Tensor) -> Tensor:
        """Teacher-forced log pi(a_t | s_t) of the recorded ``actions`` (B, T): (B, T) float64.

        Padded positions are computed too (zero states, action 0); the loss masks them by length.
        Continuous actions (B, T, A): the Gaussian log-density (:meth:`gaussian_log_probs`).
        """
        if self.continuous:
            return self.gaussian_log_probs(level, obs, actions, z)[0]
        logp = self.action_log_probs(level, obs, z)
        return logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)

"""Architecture of the skill hierarchy (docs/algorithm.md, sections 1-2); the paper's values are the defaults.

The one home of every architecture setting: ``HLSL`` takes it as ``hierarchy=HierarchyConfig(...)``
or builds it from flat keyword arguments named by its fields.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class HierarchyConfig:
    """Sizes of the hierarchy. Every number of the networks comes from here or from the env.

    :param n_levels: number of latent levels L (1 = primitives only). Paper: 3.
    :param latent_dim: size of every latent skill code z_L. Paper: 2.
    :param encoder_hidden: hidden size of every (layer-norm, bidirectional) encoder LSTM. Paper: 12.
    :param decoder_hidden: width of the decoder MLP layers. Paper: 50.
    :param decoder_layers: number of ReLU layers of the decoder MLP. Paper: 3.
    :param primitive_pairs: (observation, action) pairs per primitive training sample. Paper: 20.
    :param chunk_length: how many sub-skill periods a level groups into one period of its own sub-skill.
        A level-1 code is held for ``chunk_length`` primitive steps (7), a level-2 code inside a level-3
        skill for ``chunk_length**2`` (49) and so on. Paper: 7.
    :param n_chunks: how many sub-skills a top-level skill selects, one per period. Paper: 10, so a
        level-2 skill lasts 70 steps and a level-3 skill 490.
    :param code_scale: higher-level decoders output the lower level's code as
        ``code_scale * tanh(linear)``, keeping codes inside the region the prior covers. Reference: 2.5.
    """

    n_levels: int = 3
    latent_dim: int = 2
    encoder_hidden: int = 12
    decoder_hidden: int = 50
    decoder_layers: int = 3
    primitive_pairs: int = 20
    chunk_length: int = 7
    n_chunks: int = 10
    code_scale: float = 2.5

    def __post_init__(self) -> None:
        for name in ("n_levels", "latent_dim", "encoder_hidden", "decoder_hidden", "decoder_layers",
                     "primitive_pairs", "chunk_length", "n_chunks"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"HierarchyConfig.{name} must be a positive integer, got {value!r}")
        if not self.code_scale > 0:
            raise ValueError(f"HierarchyConfig.code_scale must be > 0, got {self.code_scale!r}")

    def sub_skill_period(self, level: int) -> int:
        """Primitive steps between two sub-skill selections of a level-``level`` skill (7, 49, 343, ...).

        Level 1 has no sub-skill; its value (``chunk_length``) is how long a level-1 code is held
        when a level-2 skill drives it, which is also the natural length of a lone level-1 skill.
        """
        self.check_level(level)
        return self.chunk_length ** max(level - 1, 1)

    def horizon(self, level: int) -> int:
        """Length of one level-``level`` skill in primitive steps (7, 70, 490, 3430 by default)."""
        self.check_level(level)
        if level == 1:
            return self.chunk_length
        return self.n_chunks * self.chunk_length ** (level - 1)

    def check_level(self, level: int) -> None:
        if not isinstance(level, int) or isinstance(level, bool) or not 1 <= level <= self.n_levels:
            raise ValueError(
                f"level must be an integer in [1, {self.n_levels}] for this {self.n_levels}-level hierarchy, "
                f"got {level!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

"""The hierarchical recurrent VAE: layer-norm LSTM encoders and skill-policy decoders per level."""

from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.model.hierarchy import SkillHierarchy

__all__ = ["HierarchyConfig", "SkillHierarchy"]

"""The HLSL algorithm (sb3-contrib layout: ``hlsl.py`` for the algorithm, ``policies.py`` for its policy)."""

from sb3_hlsl.hlsl.hlsl import HLSL, TrainingDivergedError
from sb3_hlsl.hlsl.policies import HLSLPolicy

MlpPolicy = HLSLPolicy

__all__ = ["HLSL", "HLSLPolicy", "MlpPolicy", "TrainingDivergedError"]

"""sb3-hlsl: Hierarchical Latent Space Learning (HLSL) for Stable-Baselines3.

Importing the package registers the ``CartPole-mod`` and ``CartPole-mod-eval`` environments.
"""

from sb3_hlsl import envs  # noqa: F401  (registers the environments)
from sb3_hlsl.envs import BatchCartPoleMod, CartPoleModEnv, EnvDescriptor, make_batch_env
from sb3_hlsl.hlsl import HLSL, HLSLPolicy, MlpPolicy, TrainingDivergedError
from sb3_hlsl.hyperparams import recommended_skill_steps, skill_agent_kwargs
from sb3_hlsl.model import HierarchyConfig, SkillHierarchy
from sb3_hlsl.runs import Leaderboard, RunSpec, SeedRecord, train_seeds
from sb3_hlsl.training.env_scaling import env_scaled_kwargs
from sb3_hlsl.training.schedule import Phase, ScheduleConfig, build_schedule, default_schedule, quick_schedule
from sb3_hlsl.training.settings import TrainSettings
from sb3_hlsl.version import __version__
from sb3_hlsl.wrappers import ObservationBound, SkillWrapper

__all__ = [
    "HLSL",
    "BatchCartPoleMod",
    "CartPoleModEnv",
    "EnvDescriptor",
    "HLSLPolicy",
    "HierarchyConfig",
    "Leaderboard",
    "MlpPolicy",
    "ObservationBound",
    "Phase",
    "RunSpec",
    "ScheduleConfig",
    "SeedRecord",
    "SkillHierarchy",
    "SkillWrapper",
    "TrainSettings",
    "TrainingDivergedError",
    "__version__",
    "build_schedule",
    "default_schedule",
    "env_scaled_kwargs",
    "make_batch_env",
    "quick_schedule",
    "recommended_skill_steps",
    "skill_agent_kwargs",
    "train_seeds",
]

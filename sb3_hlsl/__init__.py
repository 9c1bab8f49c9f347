"""sb3-hlsl: Hierarchical Latent Space Learning (HLSL) for Stable-Baselines3.

Importing the package registers the ``CartPole-mod`` and ``CartPole-mod-eval`` environments.
"""

from sb3_hlsl import envs  # noqa: F401  (registers the environments)
from sb3_hlsl.version import __version__

__all__ = ["__version__"]

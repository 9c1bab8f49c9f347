"""Evaluation of learned skills: grid metrics (success rate, lengths, cart travel) and the latent-space plot.

:func:`latent_map_image` needs the optional ``matplotlib`` extra; it is imported only when called.
"""

from sb3_hlsl.evaluation.latent_map import latent_map_image
from sb3_hlsl.evaluation.metrics import SkillMetrics, grid_posteriors, metrics_from_batch, skill_metrics

__all__ = ["SkillMetrics", "grid_posteriors", "latent_map_image", "metrics_from_batch", "skill_metrics"]

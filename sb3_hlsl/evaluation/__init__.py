"""Evaluation of learned skills: reports, the skill atlas, latent maps, videos and downstream tasks.

The per-level grid metrics (success rate, lengths, travel) are computed by
:mod:`sb3_hlsl.training.diagnostics`, which the trainer logs every iteration; they are re-exported here.

:func:`latent_map_image` needs the optional ``matplotlib`` extra; it is imported only when called.
"""

from sb3_hlsl.evaluation.latent_map import latent_map_image
from sb3_hlsl.training.diagnostics import SkillMetrics, grid_posteriors, metrics_from_batch, skill_metrics

__all__ = ["SkillMetrics", "grid_posteriors", "latent_map_image", "metrics_from_batch", "skill_metrics"]

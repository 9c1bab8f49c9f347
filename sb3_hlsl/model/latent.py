"""Constants of the latent skill space, shared by acting, planning and evaluation.

A leaf module: it imports nothing from ``sb3_hlsl``, so any subpackage can use these constants
without importing the modules that act with skills (:mod:`sb3_hlsl.wrappers`, :mod:`sb3_hlsl.hlsl`).
"""

from __future__ import annotations

__all__ = ["DEFAULT_LATENT_SCALE"]

#: the standard normal's 99th percentile, the half-width of the square [-2.326, 2.326]^d that the skill
#: grid spans (:func:`~sb3_hlsl.sampling.selection.latent_grid`); ``SkillWrapper`` maps its action box
#: onto that square with ``z = DEFAULT_LATENT_SCALE * a``
DEFAULT_LATENT_SCALE = 2.3263478740408408

"""Algorithm options beyond the paper, as extensions of the training pipeline.

``HLSL(env, extensions=[FreeBits(1.0, top_level=2), CompositionGuard(0.5)])``; on the command
line ``sb3-hlsl train --set free_bits.nats=1.0 --set composition_guard.share=0.5``. Every option
here is off unless given, but one recipe: CartPole-mod's default schedule trains with the
composition guard and the best phase unless told otherwise (:mod:`sb3_hlsl.extensions.recipes`).
A model with ``extensions=None`` trains the paper's algorithm (with the reference-bug fixes of
``TrainSettings``). Write your own by subclassing :class:`Extension`
(see :mod:`sb3_hlsl.extensions.base` for the points it can plug into) and registering it.
"""

from sb3_hlsl.extensions.base import (
    EXTENSIONS,
    Extension,
    ExtensionError,
    extension_from_dict,
    extensions_from_config,
    extensions_to_config,
    register_extension,
)
from sb3_hlsl.extensions.best_phase import BestPhase
from sb3_hlsl.extensions.beta_target import BetaTarget
from sb3_hlsl.extensions.composition_anchor import CompositionAnchor
from sb3_hlsl.extensions.composition_guard import CompositionGuard
from sb3_hlsl.extensions.diversity import Diversity
from sb3_hlsl.extensions.free_bits import FreeBits
from sb3_hlsl.extensions.legacy import REMOVED_SETTINGS, split_legacy_settings
from sb3_hlsl.extensions.level_restart import LevelRestart
from sb3_hlsl.extensions.recipes import CARTPOLE_MOD_RECIPE, RECOMMENDED, recipe_applies, recommended_extensions
from sb3_hlsl.extensions.travel import Travel
from sb3_hlsl.extensions.warm_start import WarmStart

__all__ = [
    "CARTPOLE_MOD_RECIPE",
    "EXTENSIONS",
    "RECOMMENDED",
    "REMOVED_SETTINGS",
    "BestPhase",
    "BetaTarget",
    "CompositionAnchor",
    "CompositionGuard",
    "Diversity",
    "Extension",
    "ExtensionError",
    "FreeBits",
    "LevelRestart",
    "Travel",
    "WarmStart",
    "extension_from_dict",
    "extensions_from_config",
    "extensions_to_config",
    "recipe_applies",
    "recommended_extensions",
    "register_extension",
    "split_legacy_settings",
]

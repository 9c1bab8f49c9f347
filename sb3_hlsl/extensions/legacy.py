"""Settings of models saved before the options became extensions: read them, and name the new form.

Older zips and ``run.json`` files keep the options as ``TrainSettings`` fields. A saved model still
loads: :func:`split_legacy_settings` turns those fields into extension configs. Typing an old field
as a keyword of ``HLSL`` is an error that names its new form, so no setting is silently dropped.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

__all__ = ["REMOVED_SETTINGS", "legacy_hint", "split_legacy_settings"]

#: old TrainSettings field -> (extension name, its field, the value that meant "off")
_MOVED: dict[str, tuple[str, str, Any]] = {
    "free_bits": ("free_bits", "nats", 0.0),
    "free_bits_top_level": ("free_bits", "top_level", None),
    "beta_target": ("beta_target", "beta", 1.0),
    "warm_start_share": ("warm_start", "share", 0.0),
    "composition_guard": ("composition_guard", "share", 0.0),
    "diversity_weight": ("diversity", "weight", 0.0),
}
#: options deleted because they measured harmful (docs/deviations.md, section 5), with their "off" value
#: (``diversity_weight``, removed in 068b2ac, came back as the ``diversity`` extension)
REMOVED_SETTINGS: dict[str, Any] = {"late_repulsion": False}

_NEW_FORM = {
    "free_bits": "extensions=[FreeBits(nats)] (--set free_bits.nats=X)",
    "free_bits_top_level": "extensions=[FreeBits(nats, top_level=L)] (--set free_bits.top_level=L)",
    "beta_target": "extensions=[BetaTarget(beta)] (--set beta_target.beta=B)",
    "warm_start_share": "extensions=[WarmStart(share)] (--set warm_start.share=S)",
    "composition_guard": "extensions=[CompositionGuard(share)] (--set composition_guard.share=S)",
    "diversity_weight": "extensions=[Diversity(weight)] (--set diversity.weight=W)",
    "n_cycles": "schedule=ScheduleConfig('default', n_cycles=N) (--set schedule.n_cycles=N)",
    "n_level2_cycles": "schedule=ScheduleConfig('default', n_level2_cycles=N) (--set schedule.n_level2_cycles=N)",
}


def legacy_hint(name: str) -> str | None:
    """What to write instead of the old keyword ``name`` (None: it is not an old keyword)."""
    if name in _NEW_FORM:
        where = "sb3_hlsl" if name.startswith("n_") else "sb3_hlsl.extensions"
        return f"{name!r} moved: {_NEW_FORM[name]}, from {where}"
    if name in REMOVED_SETTINGS:
        return (f"{name!r} was removed: it measured harmful (docs/deviations.md, section 5); "
                "the last version with it is commit 068b2ac")
    return None


def split_legacy_settings(settings: Mapping[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(TrainSettings fields, extension configs)`` of a saved settings dict, old or new.

    An old option set to its "off" value becomes no extension; a removed option set to anything
    else is dropped with a warning (the model acts as trained; further training goes without it).
    """
    clean = dict(settings)
    configs: dict[str, dict[str, Any]] = {}
    for old, (ext, field, off) in _MOVED.items():
        if old not in clean:
            continue
        value = clean.pop(old)
        if old == "free_bits_top_level":
            continue  # read with free_bits below
        if value != off:
            configs.setdefault(ext, {"name": ext})[field] = value
            if old == "free_bits" and settings.get("free_bits_top_level") is not None:
                configs[ext]["top_level"] = settings["free_bits_top_level"]
    for old, off in REMOVED_SETTINGS.items():
        if old in clean:
            value = clean.pop(old)
            if value != off:
                warnings.warn(
                    f"this model was trained with {old}={value!r}, an option since removed (it measured harmful); "
                    "it loads and acts as trained, and further training runs without it",
                    stacklevel=3,
                )
    return clean, list(configs.values())

"""HLSL's two configuration forms: config objects, or flat keyword arguments named by their fields."""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from typing import Any

from sb3_hlsl.extensions.legacy import legacy_hint
from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.training.schedule import QUICK_SETTINGS
from sb3_hlsl.training.settings import TrainSettings

__all__ = ["HIERARCHY_FIELDS", "SETTINGS_FIELDS", "flat_form_doc", "resolve_configs"]

#: the flat keyword arguments of HLSL: every field of HierarchyConfig and of TrainSettings, by name
HIERARCHY_FIELDS = tuple(f.name for f in dataclasses.fields(HierarchyConfig))
SETTINGS_FIELDS = tuple(f.name for f in dataclasses.fields(TrainSettings))


def resolve_configs(
    hierarchy: HierarchyConfig | None,
    settings: TrainSettings | None,
    flat: dict[str, Any],
    quick: bool = False,
) -> tuple[HierarchyConfig, TrainSettings]:
    """The two config objects from the object form, the flat form (field names) or neither.

    Each field's default lives in its dataclass only; ``quick`` starts the settings from the quick
    schedule's :data:`~sb3_hlsl.training.schedule.QUICK_SETTINGS` instead. One config given both
    ways is ambiguous, so that is an error rather than a silent merge.
    """
    unknown = sorted(set(flat) - set(HIERARCHY_FIELDS) - set(SETTINGS_FIELDS))
    moved = [hint for hint in map(legacy_hint, unknown) if hint is not None]
    if moved:
        raise TypeError("HLSL got old keyword argument(s): " + "; ".join(moved))
    if unknown:
        hints = []
        for name in unknown:
            close = difflib.get_close_matches(name, HIERARCHY_FIELDS + SETTINGS_FIELDS, n=1)
            hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise TypeError(
            f"HLSL got unknown keyword argument(s) {', '.join(hints)}; the flat keywords are the fields of "
            "HierarchyConfig and TrainSettings (see help(HLSL))"
        )
    flat_hierarchy = {k: v for k, v in flat.items() if k in HIERARCHY_FIELDS}
    flat_settings = {k: v for k, v in flat.items() if k in SETTINGS_FIELDS}
    for obj, cls, given in ((hierarchy, HierarchyConfig, flat_hierarchy), (settings, TrainSettings, flat_settings)):
        if obj is not None and not isinstance(obj, cls):
            raise TypeError(f"expected a {cls.__name__} object, got {type(obj).__name__}")
        if obj is not None and given:
            raise TypeError(
                f"{cls.__name__} given twice: as an object and as keyword(s) {sorted(given)}; pass one form "
                f"(e.g. dataclasses.replace(obj, {next(iter(given))}=...))"
            )
    if hierarchy is None:
        hierarchy = HierarchyConfig(**flat_hierarchy)
    if settings is None:
        base = {**QUICK_SETTINGS} if quick else {}
        settings = TrainSettings(**{**base, **flat_settings})
    return hierarchy, settings


def flat_form_doc() -> str:
    """The ``:param:`` lines of both config dataclasses, for HLSL's docstring (one source)."""
    lines = ["", "    Flat keyword arguments (fields of ``HierarchyConfig``, then of ``TrainSettings``):", ""]
    for cls in (HierarchyConfig, TrainSettings):
        doc = inspect.getdoc(cls) or ""
        lines += ["    " + line for line in doc.splitlines() if line.startswith((":param", "    "))]
    return "\n".join(lines) + "\n"

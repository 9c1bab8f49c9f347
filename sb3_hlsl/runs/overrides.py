"""``--set field=value``: one setting of a run from the command line, checked against the dataclasses.

Three kinds of names, one syntax:

- ``--set batch_size=16``: a field of ``HierarchyConfig`` or ``TrainSettings`` (HLSL's flat keywords);
- ``--set schedule.n_cycles=2``: a field of :class:`~sb3_hlsl.training.schedule.ScheduleConfig`;
- ``--set free_bits.nats=1.0``: a field of a registered extension, which the run then uses
  (``--extension composition_guard`` adds one with its defaults).

The extensions start from the env's recipe (:func:`~sb3_hlsl.extensions.recommended_extensions`:
on CartPole-mod's default schedule the composition guard and the best phase), which ``--set`` and
``--extension`` edit; ``--reference`` starts from none, the paper's algorithm.

Values are read as JSON where they parse (``16``, ``1e-3``, ``true``, ``null``, ``[4, 7]``), as
``true``/``false``/``none`` in any case, and as plain strings otherwise; the dataclasses then
check them, so a wrong value is the same clear error as in Python.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
from collections.abc import Mapping, Sequence
from typing import Any

from sb3_hlsl.extensions.base import EXTENSIONS, ExtensionError, extension_from_dict, field_names
from sb3_hlsl.hlsl.config import HIERARCHY_FIELDS, SETTINGS_FIELDS
from sb3_hlsl.model.config import HierarchyConfig
from sb3_hlsl.training.schedule import ScheduleConfig
from sb3_hlsl.training.settings import TrainSettings

__all__ = [
    "OverrideError", "add_override_arguments", "apply_overrides", "known_names", "parse_value", "starting_extensions",
]

_SCHEDULE_FIELDS = tuple(f.name for f in dataclasses.fields(ScheduleConfig) if f.name != "name")


class OverrideError(ValueError):
    """A ``--set`` or ``--extension`` the dataclasses reject; the message names the fix."""


def parse_value(text: str) -> Any:
    """A ``--set`` value: JSON where it parses, true/false/none in any case, else the string itself."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered in ("none", "null"):
        return None
    try:
        return json.loads(text)
    except ValueError:
        return text


def known_names() -> list[str]:
    """Every name ``--set`` takes (for the help text and the did-you-mean hints)."""
    names = [*HIERARCHY_FIELDS, *SETTINGS_FIELDS, *(f"schedule.{f}" for f in _SCHEDULE_FIELDS)]
    for name, cls in sorted(EXTENSIONS.items()):
        names += [f"{name}.{f}" for f in field_names(cls)]
    return names


def _unknown(name: str) -> OverrideError:
    close = difflib.get_close_matches(name, known_names(), n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return OverrideError(
        f"--set {name}: unknown setting{hint}. Names are fields of HierarchyConfig / TrainSettings (batch_size), "
        f"schedule.<field> ({', '.join(_SCHEDULE_FIELDS)}) or <extension>.<field> (extensions: "
        f"{', '.join(sorted(EXTENSIONS))})"
    )


def apply_overrides(
    hlsl_kwargs: Mapping[str, Any], assignments: Sequence[str] = (), extensions: Sequence[str] = ()
) -> dict[str, Any]:
    """``hlsl_kwargs`` with the ``--set`` assignments and ``--extension`` names applied, every value checked.

    The extensions end up in ``hlsl_kwargs["extensions"]`` as config dicts, the schedule's knobs in
    ``hlsl_kwargs["schedule"]`` as a ScheduleConfig dict (a name alone stays a name).
    """
    out = dict(hlsl_kwargs)
    listed = "extensions" in out  # a list given (a recipe, or [] for the paper's algorithm) stays a list
    configs: dict[str, dict[str, Any]] = {c["name"]: dict(c) for c in out.pop("extensions", None) or []}
    schedule = out.get("schedule", "default")
    schedule_fields: dict[str, Any] = {} if isinstance(schedule, str) else dict(schedule)
    given: dict[str, str] = {}
    for name in extensions:
        if name not in EXTENSIONS:
            close = difflib.get_close_matches(name, list(EXTENSIONS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise OverrideError(f"--extension {name}: unknown extension{hint}; the extensions are "
                                f"{', '.join(sorted(EXTENSIONS))}")
        configs.setdefault(name, {"name": name})
    for item in assignments:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise OverrideError(f"--set takes field=value (e.g. --set batch_size=16), got {item!r}")
        if name in given:
            raise OverrideError(f"--set {name} is given twice ({given[name]!r} and {item!r}); give it once")
        given[name] = item
        value = parse_value(text)
        prefix, dot, field = name.partition(".")
        if not dot:
            if name not in HIERARCHY_FIELDS and name not in SETTINGS_FIELDS:
                raise _unknown(name)
            out[name] = value
        elif prefix == "schedule":
            if field not in _SCHEDULE_FIELDS:
                raise _unknown(name)
            schedule_fields[field] = value
        elif prefix in EXTENSIONS:
            if field not in field_names(EXTENSIONS[prefix]):
                raise _unknown(name)
            configs.setdefault(prefix, {"name": prefix})[field] = value
        else:
            raise _unknown(name)
    if schedule_fields:
        base = {"name": schedule} if isinstance(schedule, str) else {}
        out["schedule"] = {**base, **schedule_fields}
    if configs or listed:
        out["extensions"] = list(configs.values())
    _check(out)
    return out


def starting_extensions(env: Any, n_levels: int, schedule: Any, reference: bool = False) -> list[dict[str, Any]]:
    """The extensions ``--set`` and ``--extension`` edit: none with ``--reference``, else the env's recipe."""
    from sb3_hlsl.extensions import extensions_to_config, recommended_extensions

    return [] if reference else extensions_to_config(recommended_extensions(env, n_levels, schedule))


def _check(kwargs: Mapping[str, Any]) -> None:
    """Build every config the kwargs describe, so a bad value fails here with the dataclass's own message."""
    try:
        HierarchyConfig(**{k: v for k, v in kwargs.items() if k in HIERARCHY_FIELDS})
        TrainSettings(**{k: v for k, v in kwargs.items() if k in SETTINGS_FIELDS})
        schedule = kwargs.get("schedule")
        if isinstance(schedule, Mapping):
            ScheduleConfig(**schedule)
        for config in kwargs.get("extensions") or []:
            extension_from_dict(config)
    except (ValueError, TypeError, ExtensionError) as err:
        raise OverrideError(f"--set: {err}") from None


def add_override_arguments(parser: argparse.ArgumentParser) -> None:
    """``--set`` and ``--extension`` of ``sb3-hlsl train`` (into ``args.overrides`` / ``args.extensions``)."""
    settings = parser.add_argument_group(
        "settings and extensions (every sweep of the docs runs from here)",
        "--set takes a field of HierarchyConfig or TrainSettings (--set batch_size=16), of the schedule "
        "(--set schedule.n_cycles=2) or of an extension, which the run then uses (--set free_bits.nats=1.0). "
        "Extensions: " + ", ".join(f"{n} ({', '.join(field_names(c))})" for n, c in sorted(EXTENSIONS.items()))
        + ". Values are JSON (16, 1e-3, true, null, [4, 7]); the dataclasses check them.")
    settings.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="overrides",
                          help="one setting; repeat for more, e.g. --set free_bits.nats=1.0 "
                          "--set free_bits.top_level=2")
    settings.add_argument("--extension", action="append", default=[], metavar="NAME", dest="extensions",
                          help="use an extension with its default fields, e.g. --extension composition_guard")
    settings.add_argument("--reference", action="store_true",
                          help="the paper's algorithm: start from no extensions instead of the env's recipe "
                          "(CartPole-mod's default schedule: composition_guard.measure=both and "
                          "best_phase.survival=true; --set and --extension edit that recipe unless this is given)")

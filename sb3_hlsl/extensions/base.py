"""The extension points of the training pipeline: :class:`Extension` and its registry.

The trainer runs a fixed pipeline per compression iteration: select skills -> sample -> filter ->
train -> accept or undo. An algorithm option beyond the paper is an :class:`Extension`: a
dataclass whose fields are its configuration, which plugs into that pipeline at the points below
and nowhere else. An option is then one module plus its test; deleting it touches no engine code.

Points, in the order an iteration meets them:

- :meth:`Extension.on_phase_start`: a phase begins (its optimiser and frozen copies exist);
- :meth:`Extension.start_variant`: where the rollouts of an unbootstrapped level >= 2 phase start;
- :meth:`Extension.selection_log_weights`: the skill selection's log weights, before resampling;
- :meth:`Extension.loss_shaping`: the ELBO's KL floor and weight of a level;
- :meth:`Extension.auxiliary_loss`: an extra term of every gradient step's loss of a level;
- :meth:`Extension.guards` / :meth:`Extension.accept`: an extension that guards a phase gets
  the finished iteration and may reject it; the trainer then undoes it (the trained level's
  weights, its optimiser state and the phase's pending data go back; random streams go on);
- :meth:`Extension.on_iteration_end`: every extension sees the finished record (to log);
- :meth:`Extension.restart_phase`: a phase's last iteration is done: True runs the phase again
  from its first iteration (the extension has reset what it restarts, e.g. the level's weights).

Every extension is saved with the model (its fields in the zip and ``run.json``, its runtime
state in the trainer's state) and can log scalars (TensorBoard ``extensions/<name>/<key>``).
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np

from sb3_hlsl.training.loss import LossShaping

if TYPE_CHECKING:
    from sb3_hlsl.sampling.data import TrajectoryBatch
    from sb3_hlsl.sampling.level_sets import StartVariant
    from sb3_hlsl.training.records import IterationRecord
    from sb3_hlsl.training.schedule import Phase
    from sb3_hlsl.training.trainer import HLSLTrainer
    from sb3_hlsl.training.vae import AuxiliaryLoss

__all__ = [
    "EXTENSIONS",
    "Extension",
    "ExtensionError",
    "check_level_range",
    "extension_from_dict",
    "extensions_from_config",
    "extensions_to_config",
    "is_int_at_least",
    "register_extension",
]

E = TypeVar("E", bound="type[Extension]")


def is_int_at_least(value: Any, minimum: int) -> bool:
    """A plain integer (a bool is not one) >= ``minimum``: the check of every integer field of an extension."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


class ExtensionError(ValueError):
    """An extension that cannot be built or combined as asked; the message names the fix."""


def check_level_range(owner: str, bottom_level: Any, top_level: Any) -> None:
    """The check of an extension's ``bottom_level`` .. ``top_level`` fields (levels >= 2; None: no top)."""
    if top_level is not None and not is_int_at_least(top_level, 2):
        raise ExtensionError(f"{owner}.top_level must be None or a level >= 2, got {top_level!r}")
    if not is_int_at_least(bottom_level, 2):
        raise ExtensionError(f"{owner}.bottom_level must be a level >= 2, got {bottom_level!r}")
    if top_level is not None and bottom_level > top_level:
        raise ExtensionError(
            f"{owner} applies to no level: bottom_level={bottom_level} is above top_level={top_level}; "
            "set bottom_level <= top_level"
        )


class Extension:
    """Base class of the training pipeline's options. Subclass as a ``@dataclass`` and register it.

    The dataclass fields are the configuration (plain JSON values: they are saved in the model
    zip and ``run.json``); state that changes while training lives in attributes that are not
    fields and travels through :meth:`state_dict`. Every method has a neutral default, so an
    extension overrides only the points it uses.
    """

    #: the registry key: the name in saved models, ``run.json`` and the CLI (``--set name.field=value``)
    name: ClassVar[str] = ""

    # ------------------------------------------------------------------ lifecycle
    def bind(self, trainer: HLSLTrainer) -> None:
        """Check the extension fits this run (its env, number of levels); raise ExtensionError if not."""

    def on_env_change(self) -> None:
        """The trainer samples from another env now: drop anything built from the old one."""

    def on_phase_start(self, trainer: HLSLTrainer, phase: Phase) -> None:
        """A phase begins: the trainer's optimiser and frozen copies for it are ready."""

    # ------------------------------------------------------------------ pipeline points
    def start_variant(self, trainer: HLSLTrainer, level: int) -> StartVariant | None:
        """Start states of a level >= 2 phase that is not bootstrapped; None: no opinion (from reset)."""
        return None

    def selection_log_weights(
        self, trainer: HLSLTrainer, level: int, batch: TrajectoryBatch, log_weights: np.ndarray
    ) -> np.ndarray:
        """The selection's (N,) log weights of the scored grid skills (``batch``: their rollouts or pairs)."""
        return log_weights

    def loss_shaping(self, level: int, shaping: LossShaping) -> LossShaping:
        """The KL floor and weight of ``level``'s ELBO (``shaping``: what the earlier extensions made)."""
        return shaping

    def auxiliary_loss(self, trainer: HLSLTrainer, level: int) -> AuxiliaryLoss | None:
        """An extra term of each gradient step's loss while ``level`` trains (None: none, the default).

        Called once per training call; the term (:data:`~sb3_hlsl.training.vae.AuxiliaryLoss`) gets the
        step's number of positions and returns a scalar whose gradient joins the ELBO's.
        """
        return None

    def guards(self, trainer: HLSLTrainer, phase: Phase) -> bool:
        """Whether this extension may reject the iterations of ``phase`` (the trainer then keeps an undo point)."""
        return False

    def accept(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> bool:
        """A guarded iteration is done: False undoes it. Called only where :meth:`guards` is True."""
        return True

    def on_iteration_end(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> None:
        """The iteration is final (accepted or undone): log with ``record.log(self.name, key, value)``."""

    def restart_phase(self, trainer: HLSLTrainer, phase: Phase, record: IterationRecord) -> bool:
        """The phase's last iteration is final: True runs the phase again from its first iteration.

        Called for every extension (each may measure); the phase repeats if any returns True. The
        extension resets what it restarts before returning; the trainer starts the phase afresh
        (a new optimiser and frozen copies), so the safe point after it is an ordinary phase start.
        """
        return False

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Runtime state at a safe point (plain values and tensors: ``torch.load(weights_only=True)``)."""
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`."""

    # ------------------------------------------------------------------ configuration
    def config(self) -> dict[str, Any]:
        """The configuration: ``{"name": ..., <field>: <value>, ...}`` (what the zip and run.json keep)."""
        if not dataclasses.is_dataclass(self):
            raise TypeError(f"{type(self).__name__} must be a dataclass to be saved")
        return {"name": self.name, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}}


#: every registered extension class by name (the options of the project, and any registered later)
EXTENSIONS: dict[str, type[Extension]] = {}


def register_extension(cls: E) -> E:
    """Class decorator: make an :class:`Extension` dataclass loadable by name (saved models, CLI)."""
    name = getattr(cls, "name", "")
    if not name or not name.isidentifier():
        raise ExtensionError(f"{cls.__name__}.name must be an identifier (e.g. 'my_option'), got {name!r}")
    if not dataclasses.is_dataclass(cls):
        raise ExtensionError(f"{cls.__name__} must be a @dataclass: its fields are its saved configuration")
    known = EXTENSIONS.get(name)
    if known is not None and known.__qualname__ != cls.__qualname__:
        raise ExtensionError(f"extension name {name!r} is taken by {known.__qualname__}")
    EXTENSIONS[name] = cls
    return cls


def _extension_class(name: str) -> type[Extension]:
    cls = EXTENSIONS.get(name)
    if cls is None:
        close = difflib.get_close_matches(name, list(EXTENSIONS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ExtensionError(
            f"unknown extension {name!r}{hint}; the registered ones are {sorted(EXTENSIONS)}. An extension "
            "defined in your own code must be imported (it registers itself) before a model using it loads"
        )
    return cls


def field_names(cls: type[Extension]) -> tuple[str, ...]:
    """The configuration fields of an extension class."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.init)  # type: ignore[arg-type]


def extension_from_dict(config: Mapping[str, Any]) -> Extension:
    """Build an extension from its :meth:`Extension.config` (``{"name": ..., fields...}``)."""
    if not isinstance(config, Mapping) or "name" not in config:
        raise ExtensionError(f"an extension's configuration is a dict with a 'name', got {config!r}")
    cls = _extension_class(str(config["name"]))
    values = {k: v for k, v in config.items() if k != "name"}
    unknown = sorted(set(values) - set(field_names(cls)))
    if unknown:
        raise ExtensionError(
            f"extension {cls.name!r} has no field(s) {unknown}; its fields are {list(field_names(cls))}"
        )
    return cls(**values)


def extensions_from_config(items: Iterable[Extension | Mapping[str, Any]] | None) -> list[Extension]:
    """Extension objects from objects or config dicts, checked: each name at most once."""
    out = [item if isinstance(item, Extension) else extension_from_dict(item) for item in items or ()]
    for item in out:
        if not type(item).name or type(item).name not in EXTENSIONS:
            raise ExtensionError(
                f"{type(item).__name__} is not a registered extension: decorate it with @register_extension"
            )
    names = [type(e).name for e in out]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ExtensionError(f"extension {', '.join(repeated)} given more than once; give each at most once")
    return out


def extensions_to_config(extensions: Sequence[Extension]) -> list[dict[str, Any]]:
    """The configs of ``extensions`` (JSON), in order."""
    return [e.config() for e in extensions]

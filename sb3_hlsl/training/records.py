"""What the training engine reports: :class:`IterationRecord`, and the :class:`TrainerHooks` it reports to."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sb3_hlsl.training.beta import BetaMode
from sb3_hlsl.training.diagnostics import SkillMetrics
from sb3_hlsl.training.schedule import Phase
from sb3_hlsl.training.vae import TrainStats

__all__ = ["IterationRecord", "TrainerHooks"]


@dataclass
class IterationRecord:
    """What one iteration did: handed to :meth:`TrainerHooks.on_iteration_end` for logging."""

    phase_index: int
    phase: Phase
    iteration: int
    n_selected: int
    beta_mode: BetaMode
    epochs: int
    train: TrainStats
    kept: dict[str, float]
    metrics: SkillMetrics
    grid_mu: np.ndarray
    grid_logvar: np.ndarray
    grid_lengths: np.ndarray
    env_steps: int = 0
    gradient_steps: int = 0
    sampling_seconds: float = 0.0
    training_seconds: float = 0.0
    phase_done: bool = False
    schedule_done: bool = False
    #: an extension rejected the iteration and the trainer undid it (:meth:`Extension.accept`)
    undone: bool = False
    #: the phase ended here and an extension runs it again from its first iteration (:meth:`Extension.restart_phase`)
    restarted: bool = False
    #: scalars the extensions logged for this iteration, as ``"<extension>/<key>"``
    extension_scalars: dict[str, float] = field(default_factory=dict)

    def log(self, extension: str, key: str, value: float) -> None:
        """Record an extension's scalar (TensorBoard ``extensions/<extension>/<key>``)."""
        self.extension_scalars[f"{extension}/{key}"] = float(value)

    def scalars(self) -> dict[str, float]:
        return {
            "n_selected": float(self.n_selected),
            "epochs": float(self.epochs),
            "sampling_seconds": self.sampling_seconds,
            "training_seconds": self.training_seconds,
            **{f"train_{k}": v for k, v in self.train.as_dict().items()},
            **{f"kept_{k}": v for k, v in self.kept.items()},
            **{f"metrics_{k}": float(v) for k, v in self.metrics.to_dict().items() if k != "level"},
            **{f"extensions/{k}": v for k, v in self.extension_scalars.items()},
        }


class TrainerHooks:
    """What the engine tells the outside world, and how the outside world stops it (``HLSL`` implements these)."""

    def on_iteration_start(self) -> None:
        """Called before every iteration :meth:`HLSLTrainer.run` starts."""

    def on_env_steps(self, total_env_steps: int) -> None:
        """Called after every sampling call with the running total of primitive env steps."""

    def on_gradient_step(self, level: int, scalars: dict[str, float]) -> None:
        """Called after every VAE gradient step with per-sample loss terms, beta and grad norm."""

    def on_iteration_end(self, record: IterationRecord) -> None:
        """Called at every safe point (the end of an iteration)."""

    def stop_requested(self) -> bool:
        """Checked at every safe point, before each iteration: True ends :meth:`HLSLTrainer.run` there."""
        return False

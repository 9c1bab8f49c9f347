"""Shared fixtures: tiny HLSL models (the 5-phase "quick" schedule runs in 1-2 s) and weight helpers."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback

from sb3_hlsl.model import HierarchyConfig, SkillHierarchy

torch.set_num_threads(1)

#: the smallest configuration that still trains every level: 3 x 3 grid, few random sequences
TINY: dict[str, Any] = {
    "schedule": "quick",
    "grid_points_per_dim": 3,
    "primitive_random_sequences": 16,
    "bootstrap_buffer": 60,
    "seed": 0,
}

#: iterations of the quick schedule for 3 levels (5 phases of one iteration)
QUICK_ITERATIONS = 5

#: a two-phase schedule with multi-iteration phases (mid-phase safe points), still well under a second
MULTI_ITERATION_SCHEDULE: list[dict[str, Any]] = [
    {"level": 1, "iterations": 2, "annealed_iterations": 1, "initial_epochs": 1, "const_epochs": 1},
    {"level": 2, "iterations": 3, "annealed_iterations": 1, "initial_epochs": 1, "const_epochs": 1},
]

#: one primitive iteration: the cheapest schedule that trains anything
ONE_ITERATION_SCHEDULE: list[dict[str, Any]] = [
    {"level": 1, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1},
]


def tiny_model(env: Any = "CartPole-mod", **overrides: Any):
    """``HLSL(env, **TINY, **overrides)``."""
    from sb3_hlsl import HLSL

    return HLSL(env, **{**TINY, **overrides})


def policy_weights(model) -> dict[str, torch.Tensor]:
    """A detached copy of every tensor of the policy's state_dict."""
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def assert_trains_level_2_only(extension) -> None:
    """A tiny two-level run with ``extension`` ends with level 1's weights bit-identical and level 2's changed."""
    runs = {}
    for extensions in ([], [extension]):
        model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=extensions).learn()
        runs[bool(extensions)] = policy_weights(model)
    level1 = [k for k in runs[False] if ".levels.0." in k]
    level2 = [k for k in runs[False] if ".levels.1." in k]
    assert level1 and level2
    assert all(torch.equal(runs[False][k], runs[True][k]) for k in level1)
    assert any(not torch.equal(runs[False][k], runs[True][k]) for k in level2)


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} of {len(a)} tensors differ, e.g. {different[:3]}"


def weights_differ(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return any(not torch.equal(a[k], b[k]) for k in a)


def position(model) -> tuple[int, int, int, int]:
    """(phase_index, iteration, env_steps, gradient_steps) of the model's trainer."""
    t = model.trainer
    return t.phase_index, t.iteration, t.env_steps, t.gradient_steps


class RecorderCallback(BaseCallback):
    """Records the weights and the schedule position at every ``on_step`` (one per iteration).

    :param stop_after: return False at this call (SB3's way to stop training).
    :param raise_at: raise ``KeyboardInterrupt`` at this call (before recording it).
    :param after_step: called with the call number after recording (e.g. to arm a fault).
    """

    def __init__(
        self,
        stop_after: int | None = None,
        raise_at: int | None = None,
        after_step: Callable[[int], None] | None = None,
    ) -> None:
        super().__init__()
        self.stop_after = stop_after
        self.raise_at = raise_at
        self.after_step = after_step
        self.weights: list[dict[str, torch.Tensor]] = []
        self.positions: list[tuple[int, int, int, int]] = []
        self.timesteps: list[int] = []
        self.training_started = 0
        self.training_ended = 0
        self.rollouts_started = 0
        self.rollouts_ended = 0

    def _on_training_start(self) -> None:
        self.training_started += 1

    def _on_training_end(self) -> None:
        self.training_ended += 1

    def _on_rollout_start(self) -> None:
        self.rollouts_started += 1

    def _on_rollout_end(self) -> None:
        self.rollouts_ended += 1

    def _on_step(self) -> bool:
        if self.raise_at is not None and self.n_calls == self.raise_at:
            raise KeyboardInterrupt
        self.weights.append(policy_weights(self.model))
        self.positions.append(position(self.model))
        self.timesteps.append(self.num_timesteps)
        if self.after_step is not None:
            self.after_step(self.n_calls)
        return self.stop_after is None or self.n_calls < self.stop_after


@pytest.fixture(scope="session")
def trained_model():
    """The tiny model trained through the whole quick schedule (seed 0). Do not train it further."""
    model = tiny_model()
    model.learn()
    return model


@pytest.fixture(scope="session")
def trained_weights(trained_model) -> dict[str, torch.Tensor]:
    """The weights of an uninterrupted quick run with seed 0 (the reference for resume tests)."""
    return policy_weights(trained_model)


@pytest.fixture(scope="session")
def multi_iteration_reference():
    """An uninterrupted run of MULTI_ITERATION_SCHEDULE (seed 0): its weights and final position."""
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE)
    model.learn()
    return policy_weights(model), position(model)


@pytest.fixture
def obs() -> np.ndarray:
    """A CartPole-mod observation near the upright start."""
    return np.array([0.01, -0.02, 0.03, 0.01], dtype=np.float32)


#: a tiny hierarchy config for evaluation/atlas tests: horizons 3 / 12 / 36
TINY_CONFIG = HierarchyConfig(encoder_hidden=4, decoder_hidden=8, decoder_layers=1, chunk_length=3, n_chunks=4)


def tiny_hierarchy(seed: int = 0) -> SkillHierarchy:
    """Horizons 3 / 12 / 36; weights scaled up so the skills differ from each other."""
    torch.manual_seed(seed)
    model = SkillHierarchy(4, 2, (1, 2, 3), TINY_CONFIG)
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(3.0)
    return model


#: TrainSettings of the tiny trainers below: a 4 x 4 grid, few random sequences, a short bootstrap buffer
FAST_TRAINING: dict[str, Any] = {"grid_points_per_dim": 4, "primitive_random_sequences": 16, "bootstrap_buffer": 100}


def tiny_trainer(schedule: list[dict[str, Any]], extensions=(), config: HierarchyConfig | None = None):
    """A seeded CartPole-mod ``HLSLTrainer`` on ``schedule`` (phase dicts); ``config``: 2 levels by default."""
    import gymnasium as gym

    import sb3_hlsl.envs  # noqa: F401  (registers CartPole-mod)
    from sb3_hlsl.training.schedule import as_schedule
    from sb3_hlsl.training.settings import TrainSettings
    from sb3_hlsl.training.trainer import HLSLTrainer

    config = config or HierarchyConfig(n_levels=2)
    torch.manual_seed(0)
    hierarchy = SkillHierarchy(4, 2, (1, 2, 3), config)
    return HLSLTrainer(hierarchy, gym.make("CartPole-mod"), as_schedule(schedule, config.n_levels),
                       TrainSettings(**FAST_TRAINING), seed=0, extensions=extensions)


def trainer_weights(trainer) -> dict[str, torch.Tensor]:
    """A detached copy of every tensor of the trainer's hierarchy."""
    return {k: v.detach().clone() for k, v in trainer.hierarchy.state_dict().items()}

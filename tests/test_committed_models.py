"""The models committed under experiments/models/ (docs/downstream.md, "Which machine trained the models").

They carry the Xeon tables of docs/downstream.md: training reproduces bit for bit on one CPU only, so
the models themselves are kept, and these tests keep them loadable by the current code and what the
docs say they are.
"""

from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
import pytest
import torch

from sb3_hlsl import HLSL
from sb3_hlsl.planning import skill_expressivity
from sb3_hlsl.sampling.selection import latent_grid

MODELS = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "models" / "sweep_xeon"


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_committed_model_loads_as_a_finished_three_level_run(seed: int) -> None:
    path = MODELS / f"seed_{seed}" / "model.zip"
    assert path.stat().st_size < 1_000_000  # saved at the end of the schedule: no reuse rollouts
    model = HLSL.load(path)
    assert model.trainer.done and model.seed == seed
    assert model.hierarchy.n_levels == 3 and model.num_timesteps > 40_000_000


def test_the_best_committed_model_holds_at_levels_1_and_2() -> None:
    """Seed 1, the multi-seed pick: its planner holds at >= 90% / 85% of the primitive planner (99% / 95%)."""
    model = HLSL.load(MODELS / "seed_1" / "model.zip")
    shares = skill_expressivity(model, levels=[1, 2], tasks=["hold"])["levels"]
    assert shares["1"]["hold"] >= 0.9
    assert shares["2"]["hold"] >= 0.85


MCC_MODELS = MODELS.parent / "mcc_xeon"
MCC_PROBE = MODELS.parents[1] / "mcc_flag_probe.py"  # experiments/mcc_flag_probe.py


def _level1_code_means(model: HLSL) -> np.ndarray:
    """Per level-1 code of a 7 x 7 grid, its mean action over the probe's MountainCar states."""
    spec = importlib.util.spec_from_file_location("mcc_flag_probe", MCC_PROBE)
    assert spec is not None and spec.loader is not None
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    return probe.level1_code_actions(model.hierarchy, torch.from_numpy(latent_grid(7, 2))).mean(axis=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_held_first_actions_give_mountain_car_codes_that_span_the_box(seed: int) -> None:
    """docs/envs.md, "Downstream: MountainCarContinuous-v0": held codes reach -0.95 / +0.92 or further; the
    paper's uniform draws never push left harder than -0.56 (seed 2: every code pushes right)."""
    held = _level1_code_means(HLSL.load(MCC_MODELS / f"held_seed{seed}" / "model.zip"))
    uniform = _level1_code_means(HLSL.load(MCC_MODELS / f"base_seed{seed}" / "model.zip"))
    assert held.min() < -0.9 and held.max() > 0.9
    assert uniform.min() > -0.6
    assert held.max() - held.min() > uniform.max() - uniform.min() + 0.4

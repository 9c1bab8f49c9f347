"""The models committed under experiments/models/ (docs/downstream.md, "Which machine trained the models").

They carry the Xeon tables of docs/downstream.md: training reproduces bit for bit on one CPU only, so
the models themselves are kept, and these tests keep them loadable by the current code and what the
docs say they are.
"""

from __future__ import annotations

import pathlib

import pytest

from sb3_hlsl import HLSL
from sb3_hlsl.planning import skill_expressivity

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

"""BetaTarget: levels >= 2 anneal up to the target KL weight and hold it; level 1 keeps the paper's 1."""

from __future__ import annotations

import pytest
from conftest import MULTI_ITERATION_SCHEDULE, tiny_model

import sb3_hlsl.hlsl.callbacks as callbacks_mod
from sb3_hlsl.extensions import BetaTarget, ExtensionError


def test_beta_target_sets_the_kl_weight_of_levels_2_and_up(monkeypatch):
    betas: dict[int, list[float]] = {}
    real = callbacks_mod.SB3Hooks.on_gradient_step

    def spy(self, level, scalars):
        betas.setdefault(level, []).append(scalars["beta"])
        real(self, level, scalars)

    monkeypatch.setattr(callbacks_mod.SB3Hooks, "on_gradient_step", spy)
    tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[BetaTarget(0.3)]).learn()
    assert max(betas[1]) > 0.99  # level 1 anneals to the reference's 1, not to the target
    assert max(betas[2]) == pytest.approx(0.3) and min(betas[2]) < 0.3  # annealed up to the target, then held


def test_beta_target_rejects_weights_outside_0_1():
    for bad in (0.0, 1.5, True):
        with pytest.raises(ExtensionError, match=r"BetaTarget.beta must be in \(0, 1\]"):
            BetaTarget(bad)


def test_beta_target_logs_the_weight_in_force():
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[BetaTarget(0.3)])
    records = [model.trainer.run_iteration() for _ in range(5)]
    assert [r.extension_scalars["beta_target/beta"] for r in records] == [1.0, 1.0, 0.3, 0.3, 0.3]

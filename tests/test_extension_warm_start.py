"""WarmStart: the unbootstrapped level phases start a share of their rollouts where their own skills end."""

from __future__ import annotations

import pytest
import torch
from conftest import MULTI_ITERATION_SCHEDULE, policy_weights, tiny_model

import sb3_hlsl.training.trainer as trainer_mod
from sb3_hlsl.extensions import ExtensionError, WarmStart
from sb3_hlsl.sampling.level_sets import FROM_RESET, StartVariant


def test_warm_start_starts_the_unbootstrapped_level_phases_partly_warm(monkeypatch):
    runs, seen = {}, {}
    real = trainer_mod.sample_level_sets
    for share in (None, 0.5):
        model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[] if share is None else [WarmStart(share)])
        calls = seen[share] = []

        def spy(ctx, level, skills, variants, *args, calls=calls, **kwargs):
            calls.append((tuple(variants), ctx.old is ctx.hierarchy))
            return real(ctx, level, skills, variants, *args, **kwargs)

        monkeypatch.setattr(trainer_mod, "sample_level_sets", spy)
        model.learn()
        runs[share] = policy_weights(model)
    assert seen[None] and all(v == (FROM_RESET,) for v, _ in seen[None])
    # every level-2 sampling call of the phase: one variant, half warm, warmed up by the model in training
    assert seen[0.5] == [((StartVariant(2, None, share=0.5),), True)] * len(seen[None])
    level1 = [k for k in runs[None] if ".levels.0." in k]
    assert all(torch.equal(runs[None][k], runs[0.5][k]) for k in level1)
    assert any(not torch.equal(runs[None][k], runs[0.5][k]) for k in runs[None] if ".levels.1." in k)


def test_warm_start_rejects_shares_outside_0_1():
    for bad in (0.0, 1.5, "half"):
        with pytest.raises(ExtensionError, match=r"WarmStart.share must be in \(0, 1\]"):
            WarmStart(bad)  # type: ignore[arg-type]


def test_warm_start_logs_the_share_in_force():
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[WarmStart(0.25)])
    records = [model.trainer.run_iteration() for _ in range(5)]
    assert [r.extension_scalars["warm_start/share"] for r in records] == [0.0, 0.0, 0.25, 0.25, 0.25]

"""FreeBits: a per-dimension KL floor at levels 2 .. top_level; level 1 and the levels above keep the paper's loss."""

from __future__ import annotations

import pytest
import torch
from conftest import MULTI_ITERATION_SCHEDULE, policy_weights, tiny_model

from sb3_hlsl.extensions import ExtensionError, FreeBits
from sb3_hlsl.training.loss import LossShaping


@pytest.mark.parametrize(("top", "floors"), [(None, {1: 0.0, 2: 1.0, 3: 1.0, 4: 1.0}), (2, {1: 0.0, 2: 1.0, 3: 0.0})])
def test_free_bits_floor_the_kl_of_the_chosen_levels(top, floors):
    model = tiny_model(extensions=[FreeBits(1.0, top_level=top)], n_levels=4 if top is None else 3)
    for level, floor in floors.items():
        assert model.trainer.loss_shaping(level) == LossShaping(free_bits=floor, beta_target=1.0)


def test_free_bits_change_level_2_training_only():
    runs = {}
    for extensions in ([], [FreeBits(1.0)]):
        model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=extensions).learn()
        runs[bool(extensions)] = policy_weights(model)
    level1 = [k for k in runs[False] if ".levels.0." in k]
    level2 = [k for k in runs[False] if ".levels.1." in k]
    assert level1 and level2
    assert all(torch.equal(runs[False][k], runs[True][k]) for k in level1)  # level 1 keeps the reference loss
    assert any(not torch.equal(runs[False][k], runs[True][k]) for k in level2)


def test_free_bits_reject_bad_fields():
    with pytest.raises(ExtensionError, match=r"FreeBits.nats must be > 0"):
        FreeBits(0.0)
    with pytest.raises(ExtensionError, match=r"FreeBits.top_level must be None or a level >= 2"):
        FreeBits(1.0, top_level=1)


def test_free_bits_log_the_floor_and_the_share_of_posteriors_under_it():
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[FreeBits(1.0)])
    records = [model.trainer.run_iteration() for _ in range(5)]
    assert all(r.extension_scalars == {} for r in records[:2])  # level 1: no floor, nothing logged
    for r in records[2:]:
        assert r.extension_scalars["free_bits/floor"] == 1.0
        assert 0.0 <= r.extension_scalars["free_bits/below_floor"] <= 1.0

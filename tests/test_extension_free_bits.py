"""FreeBits: a per-dimension KL floor at levels bottom_level .. top_level; the other levels keep the paper's loss."""

from __future__ import annotations

import pytest
import torch
from conftest import MULTI_ITERATION_SCHEDULE, assert_trains_level_2_only, policy_weights, tiny_model

from sb3_hlsl.extensions import ExtensionError, FreeBits
from sb3_hlsl.training.loss import LossShaping

#: one iteration of each level, level 3 last: nothing below it is trained after level 3 has been
LEVEL3_SCHEDULE = [
    {"level": level, "iterations": 1, "annealed_iterations": 0, "initial_epochs": 1, "const_epochs": 1}
    for level in (1, 2, 3)
]


@pytest.mark.parametrize(
    ("top", "bottom", "floors"),
    [
        (None, 2, {1: 0.0, 2: 1.0, 3: 1.0, 4: 1.0}),
        (2, 2, {1: 0.0, 2: 1.0, 3: 0.0}),
        (None, 3, {1: 0.0, 2: 0.0, 3: 1.0, 4: 1.0}),
        (3, 3, {1: 0.0, 2: 0.0, 3: 1.0, 4: 0.0}),
    ],
)
def test_free_bits_floor_the_kl_of_the_chosen_levels(top, bottom, floors):
    model = tiny_model(extensions=[FreeBits(1.0, top_level=top, bottom_level=bottom)], n_levels=len(floors))
    for level, floor in floors.items():
        assert model.trainer.loss_shaping(level) == LossShaping(free_bits=floor, beta_target=1.0)


def test_free_bits_change_level_2_training_only():
    assert_trains_level_2_only(FreeBits(1.0))  # level 1 keeps the reference loss


def test_free_bits_reject_bad_fields():
    with pytest.raises(ExtensionError, match=r"FreeBits.nats must be > 0"):
        FreeBits(0.0)
    with pytest.raises(ExtensionError, match=r"FreeBits.top_level must be None or a level >= 2"):
        FreeBits(1.0, top_level=1)
    with pytest.raises(ExtensionError, match=r"FreeBits.bottom_level must be a level >= 2"):
        FreeBits(1.0, bottom_level=1)
    with pytest.raises(ExtensionError, match=r"bottom_level=3 is above top_level=2; set bottom_level <= top_level"):
        FreeBits(1.0, top_level=2, bottom_level=3)


def test_free_bits_at_level_3_alone_leave_levels_1_and_2_as_the_paper_trains_them():
    runs = {}
    for extensions in ([], [FreeBits(1.0, bottom_level=3)]):
        model = tiny_model(schedule=LEVEL3_SCHEDULE, extensions=extensions).learn()
        runs[bool(extensions)] = policy_weights(model)
    lower = [k for k in runs[False] if ".levels.0." in k or ".levels.1." in k]
    level3 = [k for k in runs[False] if ".levels.2." in k]
    assert lower and level3
    assert all(torch.equal(runs[False][k], runs[True][k]) for k in lower)
    assert any(not torch.equal(runs[False][k], runs[True][k]) for k in level3)


def test_free_bits_log_the_floor_and_the_share_of_posteriors_under_it():
    model = tiny_model(schedule=MULTI_ITERATION_SCHEDULE, extensions=[FreeBits(1.0)])
    records = [model.trainer.run_iteration() for _ in range(5)]
    assert all(r.extension_scalars == {} for r in records[:2])  # level 1: no floor, nothing logged
    for r in records[2:]:
        assert r.extension_scalars["free_bits/floor"] == 1.0
        assert 0.0 <= r.extension_scalars["free_bits/below_floor"] <= 1.0

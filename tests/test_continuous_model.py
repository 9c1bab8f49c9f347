"""The primitive policy on a box of actions: the Gaussian decoder, its likelihood terms and box repulsion labels."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from sb3_hlsl.envs.mountain_car_batch import BatchMountainCarContinuous
from sb3_hlsl.model import SkillHierarchy
from sb3_hlsl.model.actions import ActionSpec
from sb3_hlsl.model.decoders import LOG_STD_MAX, LOG_STD_MIN
from sb3_hlsl.model.skill_stack import SkillStack
from sb3_hlsl.sampling.context import SamplingContext
from sb3_hlsl.sampling.primitive import random_action_pairs
from sb3_hlsl.sampling.repulsion import flip_continuous_actions
from sb3_hlsl.training.loss import elbo_loss

BOX = ActionSpec(2, (-2.0, 0.0), (2.0, 1.0))


def gaussian_hierarchy(seed: int = 0) -> SkillHierarchy:
    torch.manual_seed(seed)
    return SkillHierarchy(3, BOX)


def test_action_spec_maps_the_box_and_rejects_what_it_cannot_bound():
    spec = ActionSpec.from_space(spaces.Box(np.array([-2.0, 0.0]), np.array([2.0, 1.0]), dtype=np.float64))
    assert spec == BOX and spec.continuous and not ActionSpec.from_space(spaces.Discrete(3)).continuous
    u = np.array([[-1.0, -1.0], [0.0, 0.0], [1.0, 1.0], [3.0, -5.0]], dtype=np.float32)
    np.testing.assert_allclose(BOX.to_env(u), [[-2, 0], [0, 0.5], [2, 1], [2, 0]])  # clipped to the box
    np.testing.assert_allclose(BOX.from_env(BOX.to_env(u[:3])), u[:3], atol=1e-6)
    with pytest.raises(ValueError, match=r"finite bounds.*TransformAction"):
        ActionSpec.from_space(spaces.Box(-np.inf, np.inf, (1,)))
    with pytest.raises(ValueError, match="high > low"):
        ActionSpec(1, (1.0,), (1.0,))
    with pytest.raises(ValueError, match="Discrete or a 1-D Box"):
        ActionSpec.from_space(spaces.MultiDiscrete([2, 2]))
    with pytest.raises(ValueError, match="at least 2 discrete actions"):
        ActionSpec(1)


def test_the_gaussian_log_density_is_normals_and_the_kernel_peaks_at_the_mean():
    hierarchy = gaussian_hierarchy()
    obs, z = torch.randn(4, 20, 3), torch.randn(4, 2)
    mean = hierarchy.primitive_logits(obs, z.unsqueeze(1).expand(-1, 20, -1))
    assert mean.shape == (4, 20, 2) and mean.abs().max() <= 1.0
    std = hierarchy.primitive_log_std().exp().detach()
    assert torch.allclose(std, torch.full((2,), 0.3)) and LOG_STD_MIN <= math.log(float(std.min())) <= LOG_STD_MAX
    actions = torch.rand(4, 20, 2) * 2 - 1
    log_prob, kernel = hierarchy.gaussian_log_probs(1, obs, actions, z)
    expected = torch.distributions.Normal(mean.double(), std.double()).log_prob(actions.double()).sum(-1)
    torch.testing.assert_close(log_prob, expected)
    torch.testing.assert_close(hierarchy.log_probs(1, obs, actions, z), expected)
    assert (kernel > 0).all() and (kernel <= 1).all()
    _, at_mean = hierarchy.gaussian_log_probs(1, obs, mean.detach(), z)
    torch.testing.assert_close(at_mean, torch.ones_like(at_mean))
    with pytest.raises(ValueError, match="densities, not a table"):
        hierarchy.action_log_probs(1, obs, z)


def test_the_elbo_reads_the_log_density_and_puts_the_kernel_in_the_tail_term():
    log_prob = torch.tensor([[0.5, -1.0, -2.0]], dtype=torch.float64)  # a density above 1 at the first step
    kernel = torch.tensor([[0.9, 0.2, 0.1]], dtype=torch.float64)
    normal, tail = torch.tensor([[1.0, 1.0, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]])
    terms = elbo_loss(log_prob, normal, tail, torch.zeros(1), 1.0, tail_prob=kernel)
    assert terms.nll.item() == pytest.approx(-0.5 + 1.0)
    assert terms.unlikelihood.item() == pytest.approx(-math.log(1 - 0.1 + 1e-6))
    assert math.isfinite(terms.total.item())


def test_box_repulsion_labels_move_to_the_opposite_half():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(50, 20, 2)).astype(np.float32)
    actions[0, 0] = 0.0  # a label at the centre still moves
    flip = rng.random((50, 20)) < 0.5
    flip[0, 0] = True
    out = flip_continuous_actions(actions, flip, np.random.default_rng(1))
    assert out.dtype == np.float32 and np.array_equal(out[~flip], actions[~flip])
    moved, before = out[flip], actions[flip]
    nonzero = before != 0
    assert (np.sign(moved[nonzero]) == -np.sign(before[nonzero])).all()  # the other half, every dimension
    assert (np.abs(moved) <= 1).all() and (out[0, 0] != 0).all()
    with pytest.raises(ValueError, match=r"need actions \(B, P, A\)"):
        flip_continuous_actions(actions[:, :, 0], flip, rng)


def test_the_skill_stack_acts_with_the_mean_or_a_clipped_draw():
    hierarchy = gaussian_hierarchy().requires_grad_(False)
    obs = torch.randn(6, 3)
    z = torch.randn(6, 2)
    mean_action, mean = SkillStack(hierarchy, 1, z).act(obs, deterministic=True)
    assert torch.equal(mean_action, mean) and mean.shape == (6, 2)
    drawn, _ = SkillStack(hierarchy, 1, z, generator=torch.Generator().manual_seed(0)).act(obs, deterministic=False)
    assert not torch.equal(drawn, mean) and drawn.abs().max() <= 1.0
    env_actions = hierarchy.actions.to_env(mean.numpy())
    assert (env_actions[:, 0] >= -2).all() and (env_actions[:, 1] >= 0).all() and (env_actions[:, 1] <= 1).all()


@pytest.mark.parametrize("held", [False, True])
def test_first_primitive_data_draw_fresh_or_held_actions_over_the_box(held: bool) -> None:
    """"uniform" draws every step afresh; "held" one draw per sequence, held, and the env steps with them."""
    spec = ActionSpec.from_space(gym.make("MountainCarContinuous-v0").action_space)
    hierarchy = SkillHierarchy(2, spec).eval()
    stepped: list[np.ndarray] = []

    class Recording(BatchMountainCarContinuous):
        def step(self, actions: np.ndarray):
            stepped.append(np.array(actions, copy=True))
            return super().step(actions)

    ctx = SamplingContext(hierarchy, lambda n: Recording(n, seed=3), np.random.default_rng(0), torch.Generator())
    batch, steps = random_action_pairs(ctx, 64, 20, held=held)
    actions = batch.actions[..., 0].numpy()  # (64, 20), normalised to [-1, 1]
    assert steps == 64 * 20 and actions.shape == (64, 20) and (np.abs(actions) <= 1).all()
    np.testing.assert_array_equal(batch.probs, batch.actions)  # each draw is its own "policy output"
    np.testing.assert_allclose(np.stack(stepped, axis=1)[..., 0], actions, rtol=0, atol=1e-6)  # box [-1, 1]
    if held:
        assert (actions == actions[:, :1]).all()
        assert actions[:, 0].min() < -0.8 and actions[:, 0].max() > 0.8  # the draws still span the box
    else:
        assert (actions.std(axis=1) > 0.2).all()

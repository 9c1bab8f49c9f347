"""The hierarchical recurrent VAE: LSTM exactness, padding, teacher forcing vs rollouts, shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sb3_hlsl.envs import BatchCartPoleMod, make_batch_env
from sb3_hlsl.envs.testing import ToyEnv6x3
from sb3_hlsl.model import HierarchyConfig, SkillHierarchy
from sb3_hlsl.model.lstm import BiLayerNormLSTM, LayerNormLSTMCell, layer_norm
from sb3_hlsl.sampling.rollout import rollout

torch.set_default_dtype(torch.float32)


def naive_summary(lstm: BiLayerNormLSTM, x: torch.Tensor, length: int) -> torch.Tensor:
    """Per-sequence reference: forward over x[:length], backward over reversed x[:length]."""

    def run(cell: LayerNormLSTMCell, seq: torch.Tensor) -> torch.Tensor:
        state = None
        for t in range(seq.shape[0]):
            state = cell(seq[t : t + 1], state)
        assert state is not None
        return state[0][0]

    valid = x[:length]
    return torch.cat((run(lstm.forward_cell, valid), run(lstm.backward_cell, valid.flip(0))))


def randomise_norms(module: torch.nn.Module, seed: int = 0) -> None:
    """Non-trivial layer-norm gains/biases so the test exercises them."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            if "gain" in name or "bias" in name:
                p.add_(0.3 * torch.randn(p.shape, generator=gen))


def test_layer_norm_lstm_cell_init_and_update():
    torch.manual_seed(0)
    cell = LayerNormLSTMCell(5, 12)
    # Xavier-uniform (gain 0.5) per 12-row block: bound 0.5 * sqrt(6 / (5 + 12)).
    assert cell.weight_ih.abs().max() <= 0.5 * math.sqrt(6 / 17) + 1e-6
    for k in range(4):
        block = cell.weight_hh[12 * k : 12 * (k + 1)]
        torch.testing.assert_close(block @ block.T, torch.eye(12), atol=1e-5, rtol=0)
    x, h, c = torch.randn(3, 5), torch.randn(3, 12), torch.randn(3, 12)
    h_new, c_new = cell(x, (h, c))
    # Hand-written version of the cell in docs/algorithm.md, section 2 (the layer-norm LSTM).
    gates = (x @ cell.weight_ih.T + h @ cell.weight_hh.T).view(3, 4, 12)
    gates = (gates - gates.mean(-1, keepdim=True)) / torch.sqrt(gates.var(-1, unbiased=False, keepdim=True) + 1e-12)
    i, f, g, o = gates.sigmoid()[:, 0], (gates[:, 1] + 1).sigmoid(), gates[:, 2].tanh(), gates.sigmoid()[:, 3]
    cc = f * c + i * g
    cc = (cc - cc.mean(-1, keepdim=True)) / torch.sqrt(cc.var(-1, unbiased=False, keepdim=True) + 1e-12)
    torch.testing.assert_close(c_new, cc, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(h_new, o * cc.tanh(), atol=1e-5, rtol=1e-5)


def test_layer_norm_constant_input_is_finite():
    x = torch.full((2, 12), 3.0)
    y = layer_norm(x, torch.ones(12), torch.zeros(12))
    assert torch.isfinite(y).all() and y.abs().max() < 1e-3


@pytest.mark.parametrize("with_lengths", [True, False])
def test_bilstm_with_lengths_equals_naive_loop(with_lengths: bool):
    torch.manual_seed(1)
    lstm = BiLayerNormLSTM(4, 12)
    randomise_norms(lstm)
    n, t = 9, 7
    x = torch.randn(n, t, 4)
    lengths = torch.tensor([1, 7, 3, 5, 2, 7, 1, 6, 4]) if with_lengths else torch.full((n,), t)
    out = lstm(x, lengths if with_lengths else None)
    assert out.shape == (n, 24)
    for k in range(n):
        torch.testing.assert_close(out[k], naive_summary(lstm, x[k], int(lengths[k])), atol=1e-5, rtol=1e-5)


def test_bilstm_gradients_flow():
    lstm = BiLayerNormLSTM(3, 12)
    x = torch.randn(4, 7, 3, requires_grad=True)
    lstm(x, torch.tensor([7, 3, 1, 5])).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    # Positions past each length get no gradient: they cannot influence the summary.
    assert torch.all(x.grad[1, 3:] == 0) and torch.all(x.grad[2, 1:] == 0)


def small_hierarchy(n_levels: int = 3, seed: int = 0, **kwargs) -> SkillHierarchy:
    torch.manual_seed(seed)
    model = SkillHierarchy(4, 2, (1, 2, 3), HierarchyConfig(n_levels=n_levels, **kwargs))
    randomise_norms(model, seed)
    return model


@pytest.mark.parametrize("level", [2, 3])
def test_padding_cannot_leak(level: int):
    model = small_hierarchy()
    t = model.horizon(level)
    b = 6
    obs = torch.randn(b, t, 4)
    actions = torch.randint(0, 2, (b, t))
    lengths = torch.tensor([1, 7, 8, t - 1, t, 50 if level == 2 else 300])
    z = torch.randn(b, 2)
    mu, logvar = model.encode(level, obs, lengths=lengths)
    logp = model.log_probs(level, obs, actions, z)
    tampered = obs.clone()
    pad = torch.arange(t).unsqueeze(0) >= lengths.unsqueeze(1)
    tampered[pad] = 100 * torch.randn(int(pad.sum()), 4)
    mu2, logvar2 = model.encode(level, tampered, lengths=lengths)
    logp2 = model.log_probs(level, tampered, actions, z)
    torch.testing.assert_close(mu, mu2, atol=1e-6, rtol=0)
    torch.testing.assert_close(logvar, logvar2, atol=1e-6, rtol=0)
    torch.testing.assert_close(logp[~pad], logp2[~pad], atol=1e-9, rtol=0)
    # ... while changing a VALID observation does change the posterior.
    tampered[:, 0] += 1.0
    mu3, _ = model.encode(level, tampered, lengths=lengths)
    assert not torch.allclose(mu, mu3)


def test_x_is_dropped_by_every_network():
    model = small_hierarchy()
    obs = torch.randn(3, 490, 4)
    z = torch.randn(3, 2)
    shifted = obs.clone()
    shifted[..., 0] += 57.0  # the cart position
    torch.testing.assert_close(model.encode(3, obs)[0], model.encode(3, shifted)[0])
    torch.testing.assert_close(model.action_log_probs(3, obs, z), model.action_log_probs(3, shifted, z))


@pytest.mark.parametrize("level", [1, 2, 3])
def test_rollout_actions_are_teacher_forced_argmax(level: int):
    model = small_hierarchy(seed=level)
    b = 16
    env = BatchCartPoleMod(b, seed=level)
    z = torch.randn(b, 2, generator=torch.Generator().manual_seed(3))
    batch, _ = rollout(model, level, z, env, n_steps=30 if level == 1 else None)
    logp = model.action_log_probs(level, batch.observations, z)  # (B, T, A)
    valid = batch.valid_mask()
    assert valid.sum() > 0
    np.testing.assert_array_equal(logp.argmax(-1)[valid].numpy(), batch.actions[valid].numpy())
    torch.testing.assert_close(logp.exp().float()[valid], batch.probs[valid], atol=1e-5, rtol=1e-4)
    # The padding convention: zero states, action 0 after the end.
    assert torch.all(batch.observations[~valid] == 0) and torch.all(batch.actions[~valid] == 0)


@pytest.mark.slow  # checks all 490 steps of 8 rows in Python
def test_level3_rollout_reselects_sub_skills_at_their_periods():
    model = small_hierarchy(seed=5)
    b = 8
    # A pole that cannot fall (huge angle limit): every copy runs all 490 steps.
    env = BatchCartPoleMod(b, theta_threshold_radians=1e9, seed=0)
    z3 = torch.randn(b, 2)
    batch, codes = rollout(model, 3, z3, env, record_codes=True)
    obs = batch.observations
    for row in range(b):
        n = int(batch.lengths[row])
        for t in range(n):
            start2 = 49 * (t // 49)
            z2 = model.sub_skill(3, obs[row, start2], z3[row])
            torch.testing.assert_close(codes[2][row, t], z2, atol=1e-5, rtol=1e-5)
            start1 = 7 * (t // 7)
            z1 = model.sub_skill(2, obs[row, start1], codes[2][row, start1])
            torch.testing.assert_close(codes[1][row, t], z1, atol=1e-5, rtol=1e-5)
    assert torch.all(batch.lengths == 490)
    # The codes change exactly at those steps (a continuous network never repeats a code).
    for lv, period in ((1, 7), (2, 49)):
        changes = (codes[lv][:, 1:] != codes[lv][:, :-1]).any(-1).all(0)  # (489,)
        np.testing.assert_array_equal(torch.nonzero(changes).squeeze(1).numpy() + 1, np.arange(period, 490, period))


def test_rollout_variants_and_warm_start():
    model = small_hierarchy(seed=2)
    b = 64
    env = BatchCartPoleMod(b, seed=0)
    z = torch.randn(b, 2)
    gen = torch.Generator().manual_seed(0)
    _, codes_rand = rollout(model, 2, z, env, replace_prob=1.0, generator=gen, record_codes=True)
    # Random sub-skills are N(0, I) draws, not bounded 2.5*tanh codes.
    assert codes_rand[1][:, 0].abs().max() > 2.5 or codes_rand[1][:, 0].std() > 0.5
    start = np.random.default_rng(0).uniform(-0.05, 0.05, (b, 4))
    _, codes_rep = rollout(model, 2, z, env, replace_prob=0.5, generator=gen, record_codes=True, start_states=start)
    _, codes_arg = rollout(model, 2, z, env, record_codes=True, start_states=start)
    replaced = (codes_rep[1][:, 0] - codes_arg[1][:, 0]).abs().sum(-1) > 1e-6
    assert 10 < int(replaced.sum()) < 54  # about half of the copies at step 0
    # Warm start: the rollout starts from the given states; rows outside the mask are reset.
    states = np.tile([[3.0, 0.1, 0.01, -0.02]], (b, 1))
    mask = np.arange(b) % 2 == 0
    batch, _ = rollout(model, 2, z, env, start_states=states, start_mask=mask, n_top_steps=2)
    assert batch.horizon == 14
    np.testing.assert_allclose(batch.observations[mask, 0].numpy(), np.float32(states[mask]))
    assert np.abs(batch.observations[~mask, 0].numpy()).max() <= 0.05


def test_rollout_reset_mode_continues_after_termination():
    model = small_hierarchy(seed=0)
    b = 4
    env = BatchCartPoleMod(b, seed=0)
    z = torch.full((b, 400, 2), 2.0)
    batch, _ = rollout(model, 1, z, env, mode="reset")
    assert torch.all(batch.lengths == 400)
    # 400 steps of a fixed code almost surely topple the pole at least once; the run goes on.
    assert batch.terminated is not None and bool(batch.terminated.any())
    assert torch.all(batch.observations[:, -1].abs().sum(-1) > 0)


def test_other_env_shapes():
    torch.manual_seed(0)
    env = make_batch_env(ToyEnv6x3, 5, seed=0)
    assert env.observation_space.shape == (6,) and env.action_space.n == 3
    indices = env.hlsl_descriptor.network_obs_indices
    model = SkillHierarchy(6, 3, indices, HierarchyConfig(n_levels=3, chunk_length=3, n_chunks=4))
    assert model.horizon(2) == 12 and model.horizon(3) == 36
    z = torch.randn(5, 2)
    batch, _ = rollout(model, 3, z, env)
    assert batch.observations.shape == (5, 36, 6)
    assert batch.probs.shape == (5, 36, 3)
    assert batch.lengths.shape == (5,)
    mu, logvar = model.encode(3, batch.observations, lengths=batch.lengths)
    assert mu.shape == logvar.shape == (5, 2)
    logp = model.log_probs(3, batch.observations, batch.actions, z)
    assert logp.shape == (5, 36) and logp.dtype == torch.float64
    pairs = torch.randn(7, 20, 6)
    mu1, _ = model.encode(1, pairs, actions=torch.randint(0, 3, (7, 20)))
    assert mu1.shape == (7, 2)
    valid = batch.valid_mask()
    np.testing.assert_array_equal(
        model.action_log_probs(3, batch.observations, z).argmax(-1)[valid].numpy(), batch.actions[valid].numpy()
    )


def test_bad_level_and_shapes_raise():
    model = small_hierarchy()
    with pytest.raises(ValueError, match="level must be an integer in"):
        model.encode(4, torch.zeros(1, 10, 4))
    with pytest.raises(ValueError, match="must have 490 steps"):
        model.encode(3, torch.zeros(1, 70, 4))
    with pytest.raises(ValueError, match="skills but the batch env has"):
        rollout(model, 2, torch.zeros(3, 2), BatchCartPoleMod(4, seed=0))
    # a model of a 6-dimensional observation on CartPole-mod (4): one error naming both shapes and the fix
    with pytest.raises(ValueError, match=r"observations have shape \(4,\).*trained on observations of shape \(6,\)"):
        rollout(SkillHierarchy(6, 2, (1, 2, 3)), 2, torch.zeros(4, 2), BatchCartPoleMod(4, seed=0))
    with pytest.raises(ValueError, match="obs_indices"):
        SkillHierarchy(4, 2, (1, 7))

"""The fused LSTM recurrences (C++ and Python autograd nodes) against the plain autograd reference."""

from __future__ import annotations

import os
import pathlib
import time

import pytest
import torch

from sb3_hlsl.model import lstm
from sb3_hlsl.model.lstm import BiLayerNormLSTM, cpp_extension, ln_lstm_sequence, set_lstm_backend

#: CI and the development machines have a C++ compiler: there a missing extension is a failure, not a skip.
REQUIRE_CPP = os.environ.get("SB3_HLSL_ALLOW_NO_CPP") != "1"


@pytest.fixture(autouse=True)
def restore_backend():
    before = lstm.lstm_backend()
    yield
    set_lstm_backend(before)


def sequence_args(d: int, n: int, t: int, h: int, dtype: torch.dtype, seed: int = 1) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    shapes_scales = [((d, n, t, 4 * h), 0.0, 1.0), ((d, 4 * h, h), 0.0, 0.5), ((d, 1, 4, h), 1.0, 0.3),
                     ((d, 1, 4, h), 0.0, 0.3), ((d, 1, h), 1.0, 0.3), ((d, 1, h), 0.0, 0.3)]
    return tuple((offset + scale * torch.randn(shape, dtype=dtype, generator=g)).requires_grad_()
                 for shape, offset, scale in shapes_scales)


def run(backend: str, args: tuple[torch.Tensor, ...], weights: torch.Tensor | None = None):
    set_lstm_backend(backend)
    out = ln_lstm_sequence(*args)
    w = torch.ones_like(out) if weights is None else weights
    grads = torch.autograd.grad((out * w).sum(), args)
    return out.detach(), grads


def test_cpp_extension_builds_here() -> None:
    if not REQUIRE_CPP:
        pytest.skip("SB3_HLSL_ALLOW_NO_CPP=1: this machine may lack a C++ toolchain")
    assert cpp_extension() is not None


@pytest.mark.parametrize("backend", ["cpp", pytest.param("python", marks=pytest.mark.slow)])
def test_gradcheck_float64(backend: str) -> None:
    if backend == "cpp" and cpp_extension() is None:
        pytest.skip("no C++ extension (see test_cpp_extension_builds_here)")
    set_lstm_backend(backend)
    args = sequence_args(2, 3, 5, 3, torch.float64)
    assert torch.autograd.gradcheck(lambda *a: ln_lstm_sequence(*a), args, eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("backend", ["cpp", "python"])
@pytest.mark.parametrize(("dtype", "tol"), [(torch.float64, 1e-12), (torch.float32, 2e-5)])
@pytest.mark.parametrize("shape", [(1, 2, 1, 3), (2, 8, 20, 12), (2, 80, 7, 12)])
def test_outputs_and_gradients_match_the_reference(backend: str, dtype: torch.dtype, tol: float, shape) -> None:
    if backend == "cpp" and cpp_extension() is None:
        pytest.skip("no C++ extension")
    args = sequence_args(*shape, dtype)
    weights = torch.randn(*shape, dtype=dtype, generator=torch.Generator().manual_seed(2))
    out, grads = run(backend, args, weights)
    ref_out, ref_grads = run("reference", args, weights)
    assert out.shape == ref_out.shape == (shape[0], shape[1], shape[2], shape[3])
    torch.testing.assert_close(out, ref_out, rtol=tol, atol=tol)
    for name, g, r in zip(("x_proj", "w_hh", "gate_gain", "gate_bias", "cell_gain", "cell_bias"), grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=tol, atol=tol * max(1.0, float(r.abs().max())), msg=name)


@pytest.mark.parametrize("backend", ["cpp", "python"])
def test_degenerate_rows_use_the_reference_variance_floor(backend: str) -> None:
    """Zero weights and inputs make every gate vector constant: the 0.01 variance floor decides the output."""
    if backend == "cpp" and cpp_extension() is None:
        pytest.skip("no C++ extension")
    args = sequence_args(2, 3, 4, 3, torch.float64)
    with torch.no_grad():
        args[0].zero_()
        args[1].zero_()
    out, grads = run(backend, args)
    ref_out, ref_grads = run("reference", args)
    torch.testing.assert_close(out, ref_out, rtol=1e-12, atol=1e-12)
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("backend", ["cpp", "python"])
def test_no_grad_forward_and_the_bidirectional_module(backend: str) -> None:
    if backend == "cpp" and cpp_extension() is None:
        pytest.skip("no C++ extension")
    torch.manual_seed(0)
    module = BiLayerNormLSTM(5, 12)
    x = torch.randn(9, 7, 5)
    lengths = torch.tensor([7, 1, 3, 7, 5, 2, 6, 4, 7])
    set_lstm_backend("reference")
    expected = module(x, lengths)
    set_lstm_backend(backend)
    with torch.no_grad():
        torch.testing.assert_close(module(x, lengths), expected.detach(), rtol=2e-5, atol=2e-5)
    got = module(x, lengths)
    torch.testing.assert_close(got, expected, rtol=2e-5, atol=2e-5)
    grads = torch.autograd.grad(got.sum(), list(module.parameters()))
    ref = torch.autograd.grad(expected.sum(), list(module.parameters()))
    for g, r in zip(grads, ref):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-5)


def test_unknown_backend_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match=r"unknown LSTM backend 'fast'.*'cpp', 'python', 'reference'"):
        set_lstm_backend("fast")


def test_lower_encoder_features_give_the_same_posterior() -> None:
    """Level 3 reuses the frozen level-2 bottoms' summaries: encoding from them is the same encoding."""
    from conftest import tiny_hierarchy

    model = tiny_hierarchy()
    obs = torch.randn(5, model.horizon(3), 4)
    lengths = torch.tensor([model.horizon(3), 1, 10, 20, 36])
    features = model.lower_encoder_features(3, obs, lengths, chunk=2)
    assert features is not None and features.shape[:2] == (5, model.horizon(3) // model.config.chunk_length)
    assert model.lower_encoder_features(2, obs[:, : model.horizon(2)], lengths.clamp(max=model.horizon(2))) is None
    direct = model.encode(3, obs, lengths=lengths)
    reused = model.encode(3, obs, lengths=lengths, lower_features=features)
    for a, b in zip(direct, reused):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="lower_features"):
        model.encode(3, obs, lengths=lengths, lower_features=features[:, :2])


def test_a_stale_build_lock_is_removed_and_a_fresh_one_kept(tmp_path, monkeypatch):
    """A lock left by a killed build would hang every later load: one older than the limit goes, with a warning."""
    from torch.utils import cpp_extension as loader

    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))
    lock = pathlib.Path(loader._get_build_directory("probe", False)) / "lock"
    lock.touch()
    lstm._remove_stale_build_lock(loader, "probe")  # a build in progress: its lock stays
    assert lock.exists()
    old = time.time() - lstm.STALE_BUILD_LOCK_SECONDS - 60
    os.utime(lock, (old, old))
    with pytest.warns(RuntimeWarning, match="removing a stale C\\+\\+ build lock"):
        lstm._remove_stale_build_lock(loader, "probe")
    assert not lock.exists()
    lstm._remove_stale_build_lock(loader, "probe")  # no lock: nothing to do

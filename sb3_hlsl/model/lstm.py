"""Layer-norm LSTM and the bidirectional layer over variable-length sequences (docs/algorithm.md, section 2).

The encoders are tiny (hidden size 12) and the sequences short (7 to 20 steps), so the cost is
the number of small ops per time step, not arithmetic. The bidirectional layer therefore runs both
directions in ONE loop over time (weights stacked along a direction axis, one batched matmul per
step) and every sub-sequence of a level as one batch.

By default the whole recurrence is one autograd node: its forward runs the loop without recording
a graph and keeps what the backward needs; its hand-written backward runs the loop in reverse with
only the recurrent chain inside it, and computes every weight gradient once, over all steps,
after it. On CPU both loops are C++ (``lnlstm_cpu.cpp``, :class:`CppLayerNormLSTMSequence`);
elsewhere, or without a compiler, they are Python loops of ATen kernels
(:class:`LayerNormLSTMSequence`). ``set_lstm_backend("reference")`` selects the plain autograd
loop, the reference both are tested against (also in float64 with ``gradcheck``).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
import warnings
from typing import Any

import torch
from torch import Tensor, nn

#: LayerNorm epsilon of the reference (added to the variance).
LN_EPS = 1e-12
#: added to a variance below LN_EPS: keeps a constant gate vector from being blown up to +-1e6.
LN_FLOOR = 0.01
_DEGENERATE_RSTD = (2 * LN_EPS) ** -0.5
#: bias added to the forget gate after its layer norm, so fresh cells start remembering.
FORGET_BIAS = 1.0
_FORGET_SHIFT = torch.tensor([0.0, FORGET_BIAS, 0.0, 0.0]).unsqueeze(1)  # (4, 1): added to gate k


def layer_norm(x: Tensor, gain: Tensor, bias: Tensor) -> Tensor:
    """Layer norm over the last dimension with the reference's epsilon rule (docs/deviations.md, section 3.4).

    The fused kernel computes ``(x - mean) / sqrt(var + 1e-12)``; rows whose variance is below
    1e-12 (near-constant gate vectors) instead get 0.01 added to the variance, as in the reference,
    so they are not blown up to unit scale. Such rows are rare, so they take the slow path.
    """
    normed, _, rstd = torch.native_layer_norm(x, x.shape[-1:], None, None, LN_EPS)
    # rstd = 1 / sqrt(var + eps), so var < eps  <=>  rstd > 1 / sqrt(2 eps).
    degenerate = rstd.detach() > _DEGENERATE_RSTD
    if bool(degenerate.any()):
        centred = x - x.mean(dim=-1, keepdim=True)
        var = centred.pow(2).mean(dim=-1, keepdim=True)
        floored = centred * torch.rsqrt(var + LN_FLOOR * degenerate.to(var.dtype) + LN_EPS)
        normed = torch.where(degenerate, floored, normed)
    return normed * gain + bias


class LayerNormLSTMCell(nn.Module):
    """One direction of the layer-norm LSTM: no bias vectors, LN per gate and on the cell state.

    The normalised cell state is what is carried to the next step (as in the reference), so the
    cell never drifts in scale over long sequences.
    """

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        # Gate order in the stacked weights: input, forget, cell, output.
        self.weight_ih = nn.Parameter(torch.empty(4 * hidden_size, input_size))
        self.weight_hh = nn.Parameter(torch.empty(4 * hidden_size, hidden_size))
        self.gate_gain = nn.Parameter(torch.ones(4, hidden_size))
        self.gate_bias = nn.Parameter(torch.zeros(4, hidden_size))
        self.cell_gain = nn.Parameter(torch.ones(hidden_size))
        self.cell_bias = nn.Parameter(torch.zeros(hidden_size))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        h = self.hidden_size
        with torch.no_grad():
            for k in range(4):
                nn.init.xavier_uniform_(self.weight_ih[k * h : (k + 1) * h], gain=0.5)
                nn.init.orthogonal_(self.weight_hh[k * h : (k + 1) * h])
            self.gate_gain.fill_(1.0)
            self.gate_bias.zero_()
            self.cell_gain.fill_(1.0)
            self.cell_bias.zero_()

    def forward(self, x: Tensor, state: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """One step. ``x``: (N, input_size); state (h, c): (N, H) each. Returns the new (h, c)."""
        n = x.shape[0]
        if state is None:
            zeros = x.new_zeros(n, self.hidden_size)
            state = (zeros, zeros)
        h, c = state
        gates = (x @ self.weight_ih.T + h @ self.weight_hh.T).view(n, 4, self.hidden_size)
        return _cell_update(gates, c, self.gate_gain, self.gate_bias, self.cell_gain, self.cell_bias)


def _cell_update(
    gates: Tensor, c: Tensor, gate_gain: Tensor, gate_bias: Tensor, cell_gain: Tensor, cell_bias: Tensor
) -> tuple[Tensor, Tensor]:
    """Shared gate arithmetic. ``gates``: (..., 4, H) pre-activations; ``c``: (..., H)."""
    gates = layer_norm(gates, gate_gain, gate_bias)
    # One sigmoid over all four gates (the forget gate shifted by +1); tanh for the cell input.
    sig = torch.sigmoid(gates + _FORGET_SHIFT.to(gates.dtype))
    i, f, o = sig[..., 0, :], sig[..., 1, :], sig[..., 3, :]
    g = torch.tanh(gates[..., 2, :])
    c_new = layer_norm(f * c + i * g, cell_gain, cell_bias)
    h_new = o * torch.tanh(c_new)
    return h_new, c_new


def reverse_valid_prefix_index(lengths: Tensor, max_len: int) -> Tensor:
    """Index (N, T) that reverses the first ``lengths[n]`` items of each row and leaves padding in place."""
    t = torch.arange(max_len, device=lengths.device).unsqueeze(0)  # (1, T)
    lengths = lengths.unsqueeze(1)  # (N, 1)
    return torch.where(t < lengths, lengths - 1 - t, t)


#: ATen's fused layer-norm backward (one kernel; it takes the forward's per-row mean and rstd)
_layer_norm_backward = torch.ops.aten.native_layer_norm_backward

#: "cpp": the C++ loops of ``lnlstm_cpu.cpp`` on CPU (built on first use); "python": the same
#: autograd node with Python loops (any device, and CPU when the C++ build is not possible);
#: "reference": plain autograd ops. "cpp" falls back to "python" where it cannot run.
LSTM_BACKENDS = ("cpp", "python", "reference")
_BACKEND = {"name": os.environ.get("SB3_HLSL_LSTM", "cpp")}
_CPP: dict[str, Any] = {}


def set_lstm_backend(name: str) -> None:
    """Choose how the encoder recurrences run from now on (see :data:`LSTM_BACKENDS`)."""
    if name not in LSTM_BACKENDS:
        raise ValueError(f"unknown LSTM backend {name!r}; choose one of {LSTM_BACKENDS}")
    _BACKEND["name"] = name


def lstm_backend() -> str:
    """The backend set by :func:`set_lstm_backend` (default "cpp", or the ``SB3_HLSL_LSTM`` env variable)."""
    return _BACKEND["name"]


#: a build lock older than this was left by a process killed while it built (a build takes ~40 s)
STALE_BUILD_LOCK_SECONDS = 15 * 60


def _remove_stale_build_lock(loader: Any, name: str) -> None:
    """Remove the extension's build lock if a killed build left it behind.

    torch's loader takes a lock file in the build folder on every load and waits, without a
    timeout, for any lock it finds to go away: a process killed inside that window (Ctrl-C during
    the first build, a sweep worker killed by its scheduler) leaves one that hangs every later run.
    """
    try:
        lock = os.path.join(loader._get_build_directory(name, False), "lock")
        age = time.time() - os.path.getmtime(lock)
    except (AttributeError, OSError):
        return  # no lock (the normal case), or a torch whose loader keeps its folder elsewhere
    if age > STALE_BUILD_LOCK_SECONDS:
        warnings.warn(
            f"sb3_hlsl: removing a stale C++ build lock ({lock}, {age / 60:.0f} min old), left by a process "
            "killed while it built the LSTM extension",
            RuntimeWarning,
            stacklevel=3,
        )
        with contextlib.suppress(OSError):
            os.remove(lock)


def cpp_extension() -> Any | None:
    """The compiled C++ recurrence (built once per machine, about 40 s, then cached by torch), or None.

    None when it cannot be built here (no C++ compiler, no ninja): a warning says so once, and
    the Python loops of the same autograd node run instead (same results, slower steps).
    """
    if "module" not in _CPP:
        _CPP["module"] = None
        try:
            import ninja  # the build tool torch's extension loader needs, from the ninja wheel

            os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + os.environ.get("PATH", "")
            from torch.utils import cpp_extension as loader

            source = os.path.abspath(os.path.join(os.path.dirname(__file__), "lnlstm_cpu.cpp"))
            # The loops vectorise best with AVX2; the build is cached per instruction set, so a
            # shared cache folder never hands a machine code it cannot run. It is also cached per
            # install: two checkouts sharing one folder would rebuild it for each other in turn.
            wide = torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512")
            flags = ["-O3", "-fno-trapping-math"] + (["-mavx2", "-mfma"] if wide else [])
            install = hashlib.sha1(source.encode()).hexdigest()[:8]
            name = "sb3_hlsl_lnlstm_cpu" + ("_avx2" if wide else "") + "_" + install
            _remove_stale_build_lock(loader, name)
            start = time.perf_counter()
            _CPP["module"] = loader.load(name=name, sources=[source], extra_cflags=flags, verbose=False)
            _CPP["build_seconds"] = time.perf_counter() - start
        except Exception as err:  # any build or load failure: the slower Python loops still work
            warnings.warn(
                f"sb3_hlsl: the C++ LSTM recurrence could not be built ({type(err).__name__}: {err}); "
                "using the Python loops instead (slower training). Install a C++ compiler and "
                "'pip install ninja' to get it, or call sb3_hlsl.model.lstm.set_lstm_backend('python') "
                "to silence this.",
                RuntimeWarning,
                stacklevel=3,
            )
    return _CPP["module"]


def _reference_sequence(
    x_proj: Tensor, w_hh: Tensor, gate_gain: Tensor, gate_bias: Tensor, cell_gain: Tensor, cell_bias: Tensor
) -> Tensor:
    """The recurrence as plain autograd ops: the reference of :class:`LayerNormLSTMSequence`.

    ``x_proj``: (D, N, T, 4H) input projections; ``w_hh``: (D, 4H, H); ``gate_gain`` / ``gate_bias``:
    (D, 1, 4, H); ``cell_gain`` / ``cell_bias``: (D, 1, H). Returns every step's h: (D, N, T, H).
    """
    d, n, t_max, g4 = x_proj.shape
    h_size = g4 // 4
    w_hh_t = w_hh.transpose(1, 2)  # (D, H, 4H)
    h = x_proj.new_zeros(d, n, h_size)
    c = x_proj.new_zeros(d, n, h_size)
    outputs = []
    for step in range(t_max):
        gates = (x_proj[:, :, step] + torch.bmm(h, w_hh_t)).view(d, n, 4, h_size)
        h, c = _cell_update(gates, c, gate_gain, gate_bias, cell_gain, cell_bias)
        outputs.append(h)
    return torch.stack(outputs, dim=2)


def _fused_forward(
    x_proj: Tensor, w_hh: Tensor, gate_gain: Tensor, gate_bias: Tensor, cell_gain: Tensor, cell_bias: Tensor,
    keep: bool,
) -> tuple[Tensor, dict[str, Tensor] | None, bool]:
    """The recurrence without a graph: (every h (D, N, T, H), what the backward needs or None, degenerate?).

    Layer norms use the plain epsilon here; whether any row needed the reference's variance floor
    is checked once, after the loop (``degenerate``), and the caller then falls back to the exact
    per-step rule of :func:`layer_norm`. Such rows are rare (a constant gate vector).
    """
    d, n, _, g4 = x_proj.shape
    h_size = g4 // 4
    shape = (h_size,)
    w_hh_t = w_hh.transpose(1, 2)  # (D, H, 4H)
    shifted_bias = gate_bias + _FORGET_SHIFT.to(gate_bias.dtype)  # (D, 1, 4, H): forget gate +1
    h = x_proj.new_zeros(d, n, h_size)
    c = x_proj.new_zeros(d, n, h_size)
    names = ("a", "mean_a", "rstd_a", "n", "sig", "g", "c_prev", "u", "mean_u", "rstd_u", "cn", "tanh_c", "h_prev")
    saved: dict[str, list[Tensor]] = {k: [] for k in names}
    rstds: list[Tensor] = []
    hs = []
    for x_step in x_proj.unbind(2):  # one call for all T step views (Python overhead is the cost here)
        a = torch.baddbmm(x_step, h, w_hh_t).view(d, n, 4, h_size)  # (D, N, 4, H)
        normed, mean_a, rstd_a = torch.native_layer_norm(a, shape, None, None, LN_EPS)
        pre = torch.addcmul(shifted_bias, normed, gate_gain)
        sig = torch.sigmoid(pre)
        i, f, _, o = sig.unbind(2)
        g = torch.tanh(pre[:, :, 2])  # the cell input (its shift is 0)
        u = torch.addcmul(f * c, i, g)  # f * c + i * g
        cn, mean_u, rstd_u = torch.native_layer_norm(u, shape, None, None, LN_EPS)
        c_prev = c
        c = torch.addcmul(cell_bias, cn, cell_gain)
        tanh_c = torch.tanh(c)
        h_prev = h
        h = o * tanh_c
        hs.append(h)
        rstds += [rstd_a.flatten(), rstd_u.flatten()]
        if keep:
            for key, value in zip(names, (a, mean_a, rstd_a, normed, sig, g, c_prev, u, mean_u, rstd_u, cn, tanh_c,
                                          h_prev)):
                saved[key].append(value)
    degenerate = bool((torch.cat(rstds) > _DEGENERATE_RSTD).any()) if rstds else False
    # Time-major (T, D, N, ...), so the backward's per-step slices are contiguous: ATen's layer-norm
    # backward kernel reads its input and statistics as dense rows.
    stacked = {k: torch.stack(v) for k, v in saved.items()} if keep else None
    return torch.stack(hs, dim=2), stacked, degenerate


class LayerNormLSTMSequence(torch.autograd.Function):
    """Both directions' layer-norm LSTM recurrence over a whole sequence as ONE autograd node.

    Inputs as :func:`_reference_sequence`; outputs ``(h (D, N, T, H), degenerate (bool tensor))``.
    When ``degenerate`` is True the caller must recompute with the reference (the variance floor).
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, x_proj: Tensor, w_hh: Tensor, gate_gain: Tensor, gate_bias: Tensor, cell_gain: Tensor,
        cell_bias: Tensor,
    ) -> tuple[Tensor, Tensor]:
        out, saved, degenerate = _fused_forward(x_proj, w_hh, gate_gain, gate_bias, cell_gain, cell_bias, keep=True)
        assert saved is not None
        ctx.keys = tuple(saved)
        ctx.save_for_backward(*saved.values(), w_hh, gate_gain, cell_gain)
        flag = torch.tensor(degenerate)
        ctx.mark_non_differentiable(flag)
        return out, flag

    @staticmethod
    def backward(ctx: Any, d_out: Tensor, _d_flag: Tensor | None) -> tuple[Tensor, ...]:  # type: ignore[override]
        *values, w_hh, gate_gain, cell_gain = ctx.saved_tensors
        s = dict(zip(ctx.keys, values))
        d, n, _, h_size = d_out.shape
        shape = (h_size,)
        sig, g, tanh_c = s["sig"], s["g"], s["tanh_c"]  # (T, D, N, 4, H), (T, D, N, H), (T, D, N, H)
        i, f, o = sig[..., 0, :], sig[..., 1, :], sig[..., 3, :]
        # Local derivatives of every step at once; only the recurrent chain stays in the loop.
        dc_from_h = o * (1 - tanh_c * tanh_c)  # dc += dh * this
        do_from_h = tanh_c * o * (1 - o)  # d pre_o = dh * this
        du_to_gates = torch.stack((g * i * (1 - i), s["c_prev"] * f * (1 - f), i * (1 - g * g)), dim=3)  # (T,D,N,3,H)
        dh_rec = d_out.new_zeros(d, n, h_size)
        dc_rec = d_out.new_zeros(d, n, h_size)
        d_pre_steps: list[Tensor] = []
        d_a_steps: list[Tensor] = []
        d_c_steps: list[Tensor] = []
        no_affine = (True, False, False)
        # Per-step views of everything the loop reads, each made by one call.
        per_step = zip(
            d_out.unbind(2), dc_from_h.unbind(0), do_from_h.unbind(0), du_to_gates.unbind(0), f.unbind(0),
            s["u"].unbind(0), s["mean_u"].unbind(0), s["rstd_u"].unbind(0),
            s["a"].unbind(0), s["mean_a"].unbind(0), s["rstd_a"].unbind(0),
        )
        for d_out_t, dc_from_h_t, do_from_h_t, du_to_gates_t, f_t, u, mean_u, rstd_u, a, mean_a, rstd_a in reversed(
            list(per_step)
        ):
            dh = d_out_t + dh_rec
            dc = torch.addcmul(dc_rec, dh, dc_from_h_t)  # (D, N, H)
            d_c_steps.append(dc)
            du = _layer_norm_backward(dc * cell_gain, u, shape, mean_u, rstd_u, None, None, no_affine)[0]
            dc_rec = du * f_t
            d_pre = torch.cat((du.unsqueeze(2) * du_to_gates_t, (dh * do_from_h_t).unsqueeze(2)),
                              dim=2)  # (D, N, 4, H), gate order i, f, g, o
            d_pre_steps.append(d_pre)
            da = _layer_norm_backward(d_pre * gate_gain, a, shape, mean_a, rstd_a, None, None, no_affine)[0].reshape(
                d, n, 4 * h_size
            )
            d_a_steps.append(da)
            dh_rec = torch.bmm(da, w_hh)  # (D, N, H)
        d_a_all = torch.stack(d_a_steps[::-1])  # (T, D, N, 4H)
        d_pre_all = torch.stack(d_pre_steps[::-1])  # (T, D, N, 4, H)
        d_c_all = torch.stack(d_c_steps[::-1])  # (T, D, N, H)
        grads = _parameter_grads(d_a_all, s["h_prev"], d_pre_all, s["n"], d_c_all, s["cn"])
        return (d_a_all.permute(1, 2, 0, 3), *grads)


def _parameter_grads(
    d_a: Tensor, h_prev: Tensor, d_pre: Tensor, gate_hat: Tensor, d_c: Tensor, cell_hat: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The weight gradients of both fused backwards, each one reduction over all T steps and N rows.

    Time-major inputs: ``d_a`` (T, D, N, 4H), ``h_prev`` (T, D, N, H), ``d_pre`` / ``gate_hat``
    (T, D, N, 4, H), ``d_c`` / ``cell_hat`` (T, D, N, H). Returns the gradients of ``w_hh``
    (D, 4H, H), ``gate_gain`` / ``gate_bias`` (D, 1, 4, H) and ``cell_gain`` / ``cell_bias`` (D, 1, H).
    """
    d_w_hh = torch.einsum("tdng,tdnh->dgh", d_a, h_prev)
    d_gate_gain = (d_pre * gate_hat).sum(dim=(0, 2)).unsqueeze(1)
    d_gate_bias = d_pre.sum(dim=(0, 2)).unsqueeze(1)
    d_cell_gain = (d_c * cell_hat).sum(dim=(0, 2)).unsqueeze(1)
    d_cell_bias = d_c.sum(dim=(0, 2)).unsqueeze(1)
    return d_w_hh, d_gate_gain, d_gate_bias, d_cell_gain, d_cell_bias


def _cpp_forward(
    x_tm: Tensor, w_hh: Tensor, gate_gain: Tensor, gate_bias: Tensor, cell_gain: Tensor, cell_bias: Tensor,
    keep: bool,
) -> list[Tensor]:
    """Call the C++ forward with its layout (time-major input, direction-major weights, forget shift added)."""
    module = cpp_extension()
    assert module is not None
    d, h_size = w_hh.shape[0], w_hh.shape[2]
    shifted_bias = (gate_bias + _FORGET_SHIFT.to(gate_bias.dtype)).reshape(d, 4, h_size)
    return module.forward(
        x_tm.contiguous(), w_hh.transpose(1, 2).contiguous(), gate_gain.reshape(d, 4, h_size), shifted_bias,
        cell_gain.reshape(d, h_size), cell_bias.reshape(d, h_size), keep,
    )


class CppLayerNormLSTMSequence(torch.autograd.Function):
    """:class:`LayerNormLSTMSequence` with its two loops in C++ (``lnlstm_cpu.cpp``); CPU tensors only.

    Takes the time-major input projections ``x_tm`` (T, D, N, 4H) and returns h (T, D, N, H). The
    layer norms apply the reference's variance floor row by row, so no fallback is needed.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, x_tm: Tensor, w_hh: Tensor, gate_gain: Tensor, gate_bias: Tensor, cell_gain: Tensor,
        cell_bias: Tensor,
    ) -> Tensor:
        outs = _cpp_forward(x_tm, w_hh, gate_gain, gate_bias, cell_gain, cell_bias, keep=True)
        ctx.save_for_backward(*outs, w_hh, gate_gain, cell_gain)
        return outs[0]

    @staticmethod
    def backward(ctx: Any, d_h: Tensor) -> tuple[Tensor, ...]:  # type: ignore[override]
        h_all, gate_hat, gate_rstd, act, cell_hat, cell_rstd, tanh_c, c_all, w_hh, gate_gain, cell_gain = (
            ctx.saved_tensors
        )
        module = cpp_extension()
        assert module is not None
        d, h_size = w_hh.shape[0], w_hh.shape[2]
        d_a, d_pre, d_c = module.backward(
            d_h, gate_hat, gate_rstd, act, cell_hat, cell_rstd, tanh_c, c_all, w_hh.contiguous(),
            gate_gain.reshape(d, 4, h_size), cell_gain.reshape(d, h_size),
        )
        h_prev = torch.cat((torch.zeros_like(h_all[:1]), h_all[:-1]))  # (T, D, N, H)
        return (d_a, *_parameter_grads(d_a, h_prev, d_pre, gate_hat, d_c, cell_hat))


def ln_lstm_sequence(
    x_proj: Tensor, w_hh: Tensor, gate_gain: Tensor, gate_bias: Tensor, cell_gain: Tensor, cell_bias: Tensor
) -> Tensor:
    """Every step's h (D, N, T, H) of the stacked directions (shapes as :func:`_reference_sequence`)."""
    args = (x_proj, w_hh, gate_gain, gate_bias, cell_gain, cell_bias)
    backend = lstm_backend()
    grad = torch.is_grad_enabled() and any(a.requires_grad for a in args)
    if backend == "cpp" and x_proj.device.type == "cpu" and cpp_extension() is not None:
        x_tm = x_proj.permute(2, 0, 1, 3)  # (T, D, N, 4H)
        if grad:
            h_tm = CppLayerNormLSTMSequence.apply(x_tm, *args[1:])
        else:
            h_tm = _cpp_forward(x_tm, *args[1:], keep=False)[0]
        return h_tm.permute(1, 2, 0, 3)
    if backend in ("cpp", "python"):
        if grad:
            out, degenerate = LayerNormLSTMSequence.apply(*args)
            if not bool(degenerate):
                return out
        else:
            out, _, degenerate_rows = _fused_forward(*args, keep=False)
            if not degenerate_rows:
                return out
    return _reference_sequence(*args)


class BiLayerNormLSTM(nn.Module):
    """Bidirectional layer-norm LSTM that summarises each sequence into a (N, 2H) vector.

    With ``lengths`` the summary is [forward output at position len-1 ; backward output at
    position 0], where the backward direction consumed exactly the valid prefix in reverse: the
    summary never depends on padding. Without lengths every position is valid (the primitive
    encoder) and this is [forward final h ; backward final h].
    """

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        self.forward_cell = LayerNormLSTMCell(input_size, hidden_size)
        self.backward_cell = LayerNormLSTMCell(input_size, hidden_size)

    @property
    def output_size(self) -> int:
        return 2 * self.hidden_size

    def forward(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        """``x``: (N, T, input_size); ``lengths``: (N,) long in [1, T] (values outside are clamped).

        Returns the (N, 2H) summaries.
        """
        n, t_max, _ = x.shape
        if lengths is None:
            lengths = torch.full((n,), t_max, dtype=torch.long, device=x.device)
        else:
            lengths = lengths.clamp(1, t_max)
        rev = reverse_valid_prefix_index(lengths, t_max)  # (N, T)
        x_rev = torch.gather(x, 1, rev.unsqueeze(-1).expand_as(x))
        fw, bw = self.forward_cell, self.backward_cell
        h_size = self.hidden_size
        w_ih = torch.stack((fw.weight_ih, bw.weight_ih))  # (2, 4H, in)
        w_hh = torch.stack((fw.weight_hh, bw.weight_hh))  # (2, 4H, H)
        gate_gain = torch.stack((fw.gate_gain, bw.gate_gain)).unsqueeze(1)  # (2, 1, 4, H)
        gate_bias = torch.stack((fw.gate_bias, bw.gate_bias)).unsqueeze(1)
        cell_gain = torch.stack((fw.cell_gain, bw.cell_gain)).unsqueeze(1)  # (2, 1, H)
        cell_bias = torch.stack((fw.cell_bias, bw.cell_bias)).unsqueeze(1)
        # Input projections of every step at once: (2, N, T, 4H).
        x_proj = torch.einsum("dnti,dgi->dntg", torch.stack((x, x_rev)), w_ih)
        stacked = ln_lstm_sequence(x_proj, w_hh, gate_gain, gate_bias, cell_gain, cell_bias)  # (2, N, T, H)
        # Both directions' summaries sit at step len-1 (the backward run read the valid prefix reversed).
        index = (lengths - 1).view(1, n, 1, 1).expand(2, n, 1, h_size)
        summary = stacked.gather(2, index).squeeze(2)  # (2, N, H)
        return torch.cat((summary[0], summary[1]), dim=-1)


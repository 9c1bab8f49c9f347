"""Layer-norm LSTM and the bidirectional layer over variable-length sequences (docs/algorithm.md, section 2).

The encoders are tiny (hidden size 12) and the sequences short (7 to 20 steps), so the cost is
Python overhead per time step, not arithmetic. The bidirectional layer therefore runs both
directions in ONE loop over time (weights stacked along a direction axis, one batched matmul per
step) and every sub-sequence of a level as one batch.
"""

from __future__ import annotations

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
        w_hh_t = torch.stack((fw.weight_hh, bw.weight_hh)).transpose(1, 2)  # (2, H, 4H)
        gate_gain = torch.stack((fw.gate_gain, bw.gate_gain)).unsqueeze(1)  # (2, 1, 4, H)
        gate_bias = torch.stack((fw.gate_bias, bw.gate_bias)).unsqueeze(1)
        cell_gain = torch.stack((fw.cell_gain, bw.cell_gain)).unsqueeze(1)  # (2, 1, H)
        cell_bias = torch.stack((fw.cell_bias, bw.cell_bias)).unsqueeze(1)
        # Input projections of every step at once: (2, N, T, 4H).
        x_proj = torch.einsum("dnti,dgi->dntg", torch.stack((x, x_rev)), w_ih)
        h = x.new_zeros(2, n, h_size)
        c = x.new_zeros(2, n, h_size)
        outputs = []
        for step in range(t_max):
            gates = (x_proj[:, :, step] + torch.bmm(h, w_hh_t)).view(2, n, 4, h_size)
            h, c = _cell_update(gates, c, gate_gain, gate_bias, cell_gain, cell_bias)
            outputs.append(h)
        # Both directions' summaries sit at step len-1 (the backward run read the valid prefix reversed).
        stacked = torch.stack(outputs, dim=2)  # (2, N, T, H)
        index = (lengths - 1).view(1, n, 1, 1).expand(2, n, 1, h_size)
        summary = stacked.gather(2, index).squeeze(2)  # (2, N, H)
        return torch.cat((summary[0], summary[1]), dim=-1)


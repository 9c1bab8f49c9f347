// The layer-norm LSTM recurrence of sb3_hlsl (both directions stacked) as two CPU loops.
//
// Why C++: the encoders are tiny (hidden size 12, batches of 8-80 sequences, 7-20 steps), so in
// Python every time step costs a dozen ATen calls of a few microseconds each, and that overhead
// is most of a training step. Here a step is one at::baddbmm (forward) or at::bmm (backward) for
// the recurrent matmul plus plain loops over the (direction, sequence) rows for everything else.
//
// The math is that of sb3_hlsl/model/lstm.py (its Python ops are the reference this file is
// tested against, in float64 with gradcheck):
//   a   = x_t + h_{t-1} W_hh^T                      per direction, (N, 4H), gate order i, f, g, o
//   n_k = LN(a_k) per gate k; pre_k = n_k * gate_gain_k + gate_bias_k (+1 on the forget gate)
//   i, f, o = sigmoid(pre_{i,f,o}); g = tanh(pre_g)
//   u   = f * c_{t-1} + i * g;  cn = LN(u);  c_t = cn * cell_gain + cell_bias;  h_t = o * tanh(c_t)
// LN uses var + 1e-12, or var + 0.01 + 1e-12 for rows whose variance is below 1e-12 (the
// reference's floor). The backward of a layer norm with a per-row constant epsilon is the usual
//   dx = rstd * (dy - mean(dy) - xhat * mean(dy * xhat)).
// All tensors are time-major and contiguous: (T, D, N, ...).

#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

constexpr double kEps = 1e-12;
constexpr double kFloor = 0.01;

// exp(x): the library's for double (exact reference for gradcheck); for float a branch-free
// Cephes-style version (range reduction to 2^k * exp(r), |r| <= ln2/2, degree-6 polynomial,
// about 1 ulp), so the loops over a row's 48 gate values vectorise (built with
// -fno-trapping-math, which lets the compiler turn the clamps into vector selects).
inline double exp_of(double x) { return std::exp(x); }
inline float exp_of(float x) {
  x = std::min(std::max(x, -87.0f), 88.0f);
  const float t = x * 1.44269504088896341f;
  const float kf = std::floor(t + 0.5f);  // round to nearest
  const int32_t k = static_cast<int32_t>(kf);
  const float r = (x - kf * 0.693359375f) + kf * 2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  int32_t bits = (k + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

template <typename scalar_t>
inline scalar_t sigmoid_of(scalar_t x) {
  return scalar_t(1) / (scalar_t(1) + exp_of(-x));
}

// tanh: the library's for double; for float Cephes' tanhf (relative error about 2e-7 everywhere):
// an odd polynomial for |x| < 0.625, where 1 - 2 / (exp(2x) + 1) would cancel, and that formula
// beyond. Both branches are computed and one selected, so the loop still vectorises.
inline double tanh_of(double x) { return std::tanh(x); }
inline float tanh_of(float x) {
  const float z = x * x;
  float p = -5.70498872745e-3f;
  p = p * z + 2.06390887954e-2f;
  p = p * z - 5.37397155531e-2f;
  p = p * z + 1.33314422036e-1f;
  p = p * z - 3.33332819422e-1f;
  const float small = x + x * z * p;
  const float big = 1.0f - 2.0f / (exp_of(2.0f * x) + 1.0f);
  return std::fabs(x) < 0.625f ? small : big;
}

// Normalise x[0..H) into xhat; returns rstd.
template <typename scalar_t>
inline scalar_t layer_norm_row(const scalar_t* x, scalar_t* xhat, int64_t H) {
  scalar_t mean = 0;
  for (int64_t h = 0; h < H; ++h) mean += x[h];
  mean /= static_cast<scalar_t>(H);
  scalar_t var = 0;
  for (int64_t h = 0; h < H; ++h) var += (x[h] - mean) * (x[h] - mean);
  var /= static_cast<scalar_t>(H);
  const scalar_t used = var < scalar_t(kEps) ? var + scalar_t(kFloor + kEps) : var + scalar_t(kEps);
  const scalar_t rstd = scalar_t(1) / std::sqrt(used);
  for (int64_t h = 0; h < H; ++h) xhat[h] = (x[h] - mean) * rstd;
  return rstd;
}

// dx = rstd * (dy - mean(dy) - xhat * mean(dy * xhat)), written to dx.
template <typename scalar_t>
inline void layer_norm_backward_row(const scalar_t* dy, const scalar_t* xhat, scalar_t rstd, scalar_t* dx,
                                    int64_t H) {
  scalar_t mean_dy = 0, mean_dyx = 0;
  for (int64_t h = 0; h < H; ++h) {
    mean_dy += dy[h];
    mean_dyx += dy[h] * xhat[h];
  }
  mean_dy /= static_cast<scalar_t>(H);
  mean_dyx /= static_cast<scalar_t>(H);
  for (int64_t h = 0; h < H; ++h) dx[h] = rstd * (dy[h] - mean_dy - xhat[h] * mean_dyx);
}

}  // namespace

// x_proj (T, D, N, 4H); w_hh_t (D, H, 4H); gate_gain, gate_bias (D, 4, H) (forget shift included in
// gate_bias); cell_gain, cell_bias (D, H). Returns [h_all (T, D, N, H)] and, with keep, also
// [gate_hat (T, D, N, 4, H), gate_rstd (T, D, N, 4), act (T, D, N, 4, H), cell_hat (T, D, N, H),
//  cell_rstd (T, D, N), tanh_c (T, D, N, H), c_all (T, D, N, H)].
std::vector<at::Tensor> lnlstm_forward(const at::Tensor& x_proj, const at::Tensor& w_hh_t,
                                       const at::Tensor& gate_gain, const at::Tensor& gate_bias,
                                       const at::Tensor& cell_gain, const at::Tensor& cell_bias, bool keep) {
  TORCH_CHECK(x_proj.dim() == 4 && x_proj.is_contiguous(), "x_proj must be a contiguous (T, D, N, 4H) tensor");
  const int64_t T = x_proj.size(0), D = x_proj.size(1), N = x_proj.size(2), G = x_proj.size(3);
  const int64_t H = G / 4;
  TORCH_CHECK(G == 4 * H && w_hh_t.sizes() == at::IntArrayRef({D, H, G}), "w_hh_t must be (D, H, 4H)");
  auto opts = x_proj.options();
  at::Tensor h_all = at::zeros({T, D, N, H}, opts);
  at::Tensor c_all = at::zeros({T, D, N, H}, opts);
  at::Tensor gate_hat, gate_rstd, act, cell_hat, cell_rstd, tanh_c;
  if (keep) {
    gate_hat = at::empty({T, D, N, 4, H}, opts);
    gate_rstd = at::empty({T, D, N, 4}, opts);
    act = at::empty({T, D, N, 4, H}, opts);
    cell_hat = at::empty({T, D, N, H}, opts);
    cell_rstd = at::empty({T, D, N}, opts);
    tanh_c = at::empty({T, D, N, H}, opts);
  }
  at::Tensor h0 = at::zeros({D, N, H}, opts);
  at::Tensor gg = gate_gain.contiguous(), gb = gate_bias.contiguous();
  at::Tensor cg = cell_gain.contiguous(), cb = cell_bias.contiguous();
  AT_DISPATCH_FLOATING_TYPES(x_proj.scalar_type(), "lnlstm_forward", [&] {
    std::vector<scalar_t> xhat(G), actv(G), u(H), chat(H);
    const scalar_t* ggp = gg.data_ptr<scalar_t>();
    const scalar_t* gbp = gb.data_ptr<scalar_t>();
    const scalar_t* cgp = cg.data_ptr<scalar_t>();
    const scalar_t* cbp = cb.data_ptr<scalar_t>();
    for (int64_t t = 0; t < T; ++t) {
      const at::Tensor h_prev = t == 0 ? h0 : h_all[t - 1];
      const at::Tensor a = at::baddbmm(x_proj[t], h_prev, w_hh_t).contiguous();  // (D, N, 4H)
      const scalar_t* ap = a.data_ptr<scalar_t>();
      const scalar_t* c_prev = t == 0 ? h0.data_ptr<scalar_t>() : c_all[t - 1].data_ptr<scalar_t>();
      scalar_t* h_out = h_all[t].data_ptr<scalar_t>();
      scalar_t* c_out = c_all[t].data_ptr<scalar_t>();
      for (int64_t d = 0; d < D; ++d) {
        for (int64_t n = 0; n < N; ++n) {
          const int64_t row = d * N + n;
          const scalar_t* arow = ap + row * G;
          scalar_t rstd_k[4];
          for (int64_t k = 0; k < 4; ++k) {
            rstd_k[k] = layer_norm_row(arow + k * H, xhat.data() + k * H, H);
            const scalar_t* gk = ggp + (d * 4 + k) * H;
            const scalar_t* bk = gbp + (d * 4 + k) * H;
            scalar_t* out = actv.data() + k * H;
            const scalar_t* xk = xhat.data() + k * H;
            if (k == 2) {
              for (int64_t j = 0; j < H; ++j) out[j] = tanh_of(xk[j] * gk[j] + bk[j]);
            } else {
              for (int64_t j = 0; j < H; ++j) out[j] = sigmoid_of(xk[j] * gk[j] + bk[j]);
            }
          }
          const scalar_t* cp = c_prev + row * H;
          for (int64_t j = 0; j < H; ++j) u[j] = actv[H + j] * cp[j] + actv[j] * actv[2 * H + j];
          const scalar_t rstd_u = layer_norm_row(u.data(), chat.data(), H);
          scalar_t* tc = keep ? tanh_c.data_ptr<scalar_t>() + (t * D * N + row) * H : u.data();  // u is free now
          for (int64_t j = 0; j < H; ++j) {
            const scalar_t c = chat[j] * cgp[d * H + j] + cbp[d * H + j];
            c_out[row * H + j] = c;
            tc[j] = tanh_of(c);
            h_out[row * H + j] = actv[3 * H + j] * tc[j];
          }
          if (keep) {
            const int64_t base = t * D * N + row;
            std::copy(xhat.begin(), xhat.end(), gate_hat.data_ptr<scalar_t>() + base * G);
            std::copy(actv.begin(), actv.end(), act.data_ptr<scalar_t>() + base * G);
            std::copy(chat.begin(), chat.end(), cell_hat.data_ptr<scalar_t>() + base * H);
            for (int64_t k = 0; k < 4; ++k) gate_rstd.data_ptr<scalar_t>()[base * 4 + k] = rstd_k[k];
            cell_rstd.data_ptr<scalar_t>()[base] = rstd_u;
          }
        }
      }
    }
  });
  if (!keep) return {h_all};
  return {h_all, gate_hat, gate_rstd, act, cell_hat, cell_rstd, tanh_c, c_all};
}

// d_h (T, D, N, H): the gradient of every output h; the saved tensors of the forward; w_hh (D, 4H, H);
// gate_gain (D, 4, H); cell_gain (D, H). Returns [d_a (T, D, N, 4H): the gradient of the gate
// pre-activations a (= of x_proj), d_pre (T, D, N, 4, H): of the post-norm gates, d_c (T, D, N, H): of c_t].
std::vector<at::Tensor> lnlstm_backward(const at::Tensor& d_h, const at::Tensor& gate_hat, const at::Tensor& gate_rstd,
                                        const at::Tensor& act, const at::Tensor& cell_hat, const at::Tensor& cell_rstd,
                                        const at::Tensor& tanh_c, const at::Tensor& c_all, const at::Tensor& w_hh,
                                        const at::Tensor& gate_gain, const at::Tensor& cell_gain) {
  const at::Tensor dh_in = d_h.contiguous();
  const int64_t T = dh_in.size(0), D = dh_in.size(1), N = dh_in.size(2), H = dh_in.size(3);
  const int64_t G = 4 * H;
  auto opts = dh_in.options();
  at::Tensor d_a = at::empty({T, D, N, G}, opts);
  at::Tensor d_pre = at::empty({T, D, N, 4, H}, opts);
  at::Tensor d_c = at::empty({T, D, N, H}, opts);
  at::Tensor dh_rec = at::zeros({D, N, H}, opts);
  at::Tensor dc_rec = at::zeros({D, N, H}, opts);
  at::Tensor gg = gate_gain.contiguous(), cg = cell_gain.contiguous(), w = w_hh.contiguous();
  AT_DISPATCH_FLOATING_TYPES(dh_in.scalar_type(), "lnlstm_backward", [&] {
    std::vector<scalar_t> dm(H), du(H), dn(G);
    const scalar_t* ggp = gg.data_ptr<scalar_t>();
    const scalar_t* cgp = cg.data_ptr<scalar_t>();
    const scalar_t* dhp = dh_in.data_ptr<scalar_t>();
    const scalar_t* ghp = gate_hat.data_ptr<scalar_t>();
    const scalar_t* grp = gate_rstd.data_ptr<scalar_t>();
    const scalar_t* acp = act.data_ptr<scalar_t>();
    const scalar_t* chp = cell_hat.data_ptr<scalar_t>();
    const scalar_t* crp = cell_rstd.data_ptr<scalar_t>();
    const scalar_t* tcp = tanh_c.data_ptr<scalar_t>();
    const scalar_t* cap = c_all.data_ptr<scalar_t>();
    scalar_t* dap = d_a.data_ptr<scalar_t>();
    scalar_t* dpp = d_pre.data_ptr<scalar_t>();
    scalar_t* dcp = d_c.data_ptr<scalar_t>();
    scalar_t* dcr = dc_rec.data_ptr<scalar_t>();
    for (int64_t t = T - 1; t >= 0; --t) {
      const scalar_t* dhr = dh_rec.data_ptr<scalar_t>();
      for (int64_t d = 0; d < D; ++d) {
        for (int64_t n = 0; n < N; ++n) {
          const int64_t row = d * N + n;
          const int64_t base = t * D * N + row;
          const scalar_t* a4 = acp + base * G;  // i, f, g, o activations
          scalar_t* dpre = dpp + base * G;
          for (int64_t j = 0; j < H; ++j) {
            const scalar_t dh = dhp[base * H + j] + dhr[row * H + j];
            const scalar_t o = a4[3 * H + j], tc = tcp[base * H + j];
            const scalar_t dc = dcr[row * H + j] + dh * o * (scalar_t(1) - tc * tc);
            dcp[base * H + j] = dc;
            dpre[3 * H + j] = dh * tc * o * (scalar_t(1) - o);
            dm[j] = dc * cgp[d * H + j];
          }
          layer_norm_backward_row(dm.data(), chp + base * H, crp[base], du.data(), H);
          const scalar_t* cprev = t == 0 ? nullptr : cap + ((t - 1) * D * N + row) * H;
          for (int64_t j = 0; j < H; ++j) {
            const scalar_t i = a4[j], f = a4[H + j], g = a4[2 * H + j];
            const scalar_t cp = cprev == nullptr ? scalar_t(0) : cprev[j];
            dcr[row * H + j] = du[j] * f;
            dpre[j] = du[j] * g * i * (scalar_t(1) - i);
            dpre[H + j] = du[j] * cp * f * (scalar_t(1) - f);
            dpre[2 * H + j] = du[j] * i * (scalar_t(1) - g * g);
          }
          for (int64_t k = 0; k < 4; ++k) {
            for (int64_t j = 0; j < H; ++j) dn[k * H + j] = dpre[k * H + j] * ggp[(d * 4 + k) * H + j];
            layer_norm_backward_row(dn.data() + k * H, ghp + base * G + k * H, grp[base * 4 + k],
                                    dap + base * G + k * H, H);
          }
        }
      }
      dh_rec = at::bmm(d_a[t], w);  // (D, N, 4H) @ (D, 4H, H): the gradient of h_{t-1}
    }
  });
  return {d_a, d_pre, d_c};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &lnlstm_forward, "layer-norm LSTM recurrence, forward (CPU)");
  m.def("backward", &lnlstm_backward, "layer-norm LSTM recurrence, backward (CPU)");
}

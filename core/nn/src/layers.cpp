// Forward/backward pairs of the trainable layers (see upperface/nn/layers.hpp).
#include "upperface/nn/layers.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <type_traits>
#include <vector>

#include "upperface/nn/kernels.hpp"

namespace upperface::nn {

namespace {
template <class T>
using Mat = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <class T>
using MapS = Eigen::Map<Mat<T>, 0, Eigen::OuterStride<>>;  // rows with an explicit stride
template <class T>
using CMapS = Eigen::Map<const Mat<T>, 0, Eigen::OuterStride<>>;
template <class T>
using Vec = Eigen::Matrix<T, Eigen::Dynamic, 1>;

template <class T>
MapS<T> rows(T* p, int r, int c, int stride) {
  return MapS<T>(p, r, c, Eigen::OuterStride<>(stride));
}
template <class T>
CMapS<T> rows(const T* p, int r, int c, int stride) {
  return CMapS<T>(p, r, c, Eigen::OuterStride<>(stride));
}
template <class T>
T sigmoid(T x) {
  return T(1) / (T(1) + std::exp(-x));
}

// The LSTM's products go through the run-time dispatched AVX-512 GEMM in float (Eigen's GEMM is
// compiled for the build's plain x86-64); double, and machines without AVX-512, keep Eigen's.
template <class T>
bool lstm_uses_gemm() {
  if constexpr (std::is_same_v<T, float>)
    return kernels_use_avx512();
  else
    return false;
}

// a (R,C) row-major into at (C,R): a per-thread buffer that only grows.
const float* transposed(std::vector<float>& at, const float* a, int R, int C) {
  if (at.size() < size_t(R) * C) at.resize(size_t(R) * C);
  Eigen::Map<Mat<float>>(at.data(), C, R) = Eigen::Map<const Mat<float>>(a, R, C).transpose();
  return at.data();
}
}  // namespace

template <class T>
void leaky_relu_forward(T* out, const T* in, size_t n, T alpha) {
  for (size_t i = 0; i < n; ++i) out[i] = in[i] > 0 ? in[i] : alpha * in[i];
}

template <class T>
void leaky_relu_backward(T* din, const T* dout, const T* in, size_t n, T alpha) {
  for (size_t i = 0; i < n; ++i) din[i] += in[i] > 0 ? dout[i] : alpha * dout[i];
}

template <class T>
void lstm_forward(T* y, T* gates, T* c, T* h, const T* x, const T* mask, const T* w_ih, const T* w_hh,
                  const T* b_ih, const T* b_hh, const LstmDims& d) {
  const int B = d.B, Tn = d.T, D = d.D, H = d.H, G = 4 * H;
  const int ys = d.y_stride ? d.y_stride : H;
  // Input projection for every step at once: gates[B*T,4H] = x · w_ih^T + b_ih + b_hh.
  auto Gall = rows(gates, B * Tn, G, G);
  Vec<T> bias = Eigen::Map<const Vec<T>>(b_ih, G) + Eigen::Map<const Vec<T>>(b_hh, G);
  const bool kern = lstm_uses_gemm<T>();
  const float* whh_t = nullptr;  // w_hh^T (H,4H) for the kernel path
  if constexpr (std::is_same_v<T, float>) {
    if (kern) {
      thread_local std::vector<float> wt_ih, wt_hh;
      Gall.rowwise() = bias.transpose();
      gemm_nn(gates, G, x, D, transposed(wt_ih, w_ih, G, D), G, B * Tn, G, D, true);
      whh_t = transposed(wt_hh, w_hh, G, H);
    }
  }
  if (!kern) {
    Gall.noalias() = rows(x, B * Tn, D, D) * rows(w_ih, G, D, D).transpose();
    Gall.rowwise() += bias.transpose();
  }
  auto Whh = rows(w_hh, G, H, H);
  for (int s = 0; s < Tn; ++s) {
    const int t = d.reverse ? Tn - 1 - s : s;
    const int tp = d.reverse ? t + 1 : t - 1;  // previous step in processing order
    auto Gt = rows(gates + size_t(t) * G, B, G, Tn * G);
    if (s > 0) {
      if constexpr (std::is_same_v<T, float>) {
        if (kern) gemm_nn(gates + size_t(t) * G, Tn * G, h + size_t(tp) * H, Tn * H, whh_t, G, B, G, H, true);
      }
      if (!kern) Gt.noalias() += rows(h + size_t(tp) * H, B, H, Tn * H) * Whh.transpose();
    }
    for (int b = 0; b < B; ++b) {
      T* g = gates + (size_t(b) * Tn + t) * G;
      T* cb = c + (size_t(b) * Tn + t) * H;
      T* hb = h + (size_t(b) * Tn + t) * H;
      T* yb = y + (size_t(b) * Tn + t) * ys;
      const T* cprev = s > 0 ? c + (size_t(b) * Tn + tp) * H : nullptr;
      const T* hprev = s > 0 ? h + (size_t(b) * Tn + tp) * H : nullptr;
      if (mask[size_t(b) * Tn + t] == T(0)) {
        for (int j = 0; j < H; ++j) {
          cb[j] = cprev ? cprev[j] : T(0);
          hb[j] = hprev ? hprev[j] : T(0);
          yb[j] = T(0);
        }
        std::fill(g, g + G, T(0));
        continue;
      }
      if constexpr (std::is_same_v<T, float>) {
        lstm_cell_forward(g, cb, hb, cprev, H);  // vectorised on AVX-512
        std::copy(hb, hb + H, yb);
      } else {
        for (int j = 0; j < H; ++j) {
          const T ig = sigmoid(g[j]), fg = sigmoid(g[H + j]), gg = std::tanh(g[2 * H + j]),
                  og = sigmoid(g[3 * H + j]);
          g[j] = ig, g[H + j] = fg, g[2 * H + j] = gg, g[3 * H + j] = og;
          cb[j] = fg * (cprev ? cprev[j] : T(0)) + ig * gg;
          hb[j] = og * std::tanh(cb[j]);
          yb[j] = hb[j];
        }
      }
    }
  }
}

template <class T>
void lstm_backward(T* dx, T* dw_ih, T* dw_hh, T* db_ih, T* db_hh, const T* dy, const T* gates, const T* c,
                   const T* h, const T* x, const T* mask, const T* w_ih, const T* w_hh, T* dgates, T* scratch,
                   const LstmDims& d) {
  const int B = d.B, Tn = d.T, D = d.D, H = d.H, G = 4 * H;
  const int ys = d.y_stride ? d.y_stride : H;
  T* dh_next = scratch;          // [B,H] gradient reaching the state from later steps (in order)
  T* dc_next = scratch + B * H;  // [B,H]
  std::fill(dh_next, dh_next + 2 * size_t(B) * H, T(0));
  auto Whh = rows(w_hh, G, H, H);
  const bool kern = lstm_uses_gemm<T>();
  Mat<T> pass(B, H);  // pass-through part of dh for masked steps
  std::vector<T> tanh_c(static_cast<size_t>(H)), zero_c(static_cast<size_t>(H), T(0));  // tanh(c_t); c_{-1}
  for (int s = Tn - 1; s >= 0; --s) {
    const int t = d.reverse ? Tn - 1 - s : s;
    const int tp = d.reverse ? t + 1 : t - 1;
    pass.setZero();
    for (int b = 0; b < B; ++b) {
      T* dg = dgates + (size_t(b) * Tn + t) * G;
      T* dhn = dh_next + size_t(b) * H;
      T* dcn = dc_next + size_t(b) * H;
      if (mask[size_t(b) * Tn + t] == T(0)) {
        std::fill(dg, dg + G, T(0));
        for (int j = 0; j < H; ++j) pass(b, j) = dhn[j];  // h_t = h_prev, c_t = c_prev: dc_next unchanged
        continue;
      }
      const T* g = gates + (size_t(b) * Tn + t) * G;
      const T* cb = c + (size_t(b) * Tn + t) * H;
      const T* cprev = s > 0 ? c + (size_t(b) * Tn + tp) * H : zero_c.data();
      const T* dyb = dy + (size_t(b) * Tn + t) * ys;
      if constexpr (std::is_same_v<T, float>) {
        lstm_cell_backward(dg, dcn, g, cb, cprev, dyb, dhn, H);  // vectorised on AVX-512
        continue;
      }
      for (int j = 0; j < H; ++j) tanh_c[size_t(j)] = std::tanh(cb[j]);
      for (int j = 0; j < H; ++j) {
        const T ig = g[j], fg = g[H + j], gg = g[2 * H + j], og = g[3 * H + j];
        const T dh = dyb[j] + dhn[j];
        const T tc = tanh_c[size_t(j)];
        const T dc = dcn[j] + dh * og * (T(1) - tc * tc);
        const T cp = cprev[j];
        dg[j] = dc * gg * ig * (T(1) - ig);
        dg[H + j] = dc * cp * fg * (T(1) - fg);
        dg[2 * H + j] = dc * ig * (T(1) - gg * gg);
        dg[3 * H + j] = dh * tc * og * (T(1) - og);
        dcn[j] = dc * fg;
      }
    }
    auto dGt = rows(dgates + size_t(t) * G, B, G, Tn * G);
    auto dHn = rows(dh_next, B, H, H);
    if (s > 0) {
      if constexpr (std::is_same_v<T, float>) {
        if (kern) gemm_nn(dh_next, H, dgates + size_t(t) * G, Tn * G, w_hh, H, B, H, G, false);
      }
      if (!kern) dHn.noalias() = dGt * Whh;
      dHn += pass;
      if (!kern) rows(dw_hh, G, H, H).noalias() += dGt.transpose() * rows(h + size_t(tp) * H, B, H, Tn * H);
    }
  }
  auto dG = rows(dgates, B * Tn, G, G);
  if constexpr (std::is_same_v<T, float>) {
    if (kern) {
      // dw_hh += sum over steps of dG_t^T h_prev: per sequence one product over its T-1 steps
      // (step t pairs with h at t-1, or t+1 in reverse; masked steps have dG_t = 0).
      if (Tn > 1)
        for (int b = 0; b < B; ++b) {
          const size_t row = size_t(b) * Tn;
          gemm_tn(dw_hh, H, dgates + (row + (d.reverse ? 0 : 1)) * G, G, h + (row + (d.reverse ? 1 : 0)) * H, H,
                  G, H, Tn - 1, true);
        }
      if (dx) gemm_nn(dx, D, dgates, G, w_ih, D, B * Tn, D, G, true);
      gemm_tn(dw_ih, D, dgates, G, x, D, G, D, B * Tn, true);
    }
  }
  if (!kern) {
    if (dx) rows(dx, B * Tn, D, D).noalias() += dG * rows(w_ih, G, D, D);
    rows(dw_ih, G, D, D).noalias() += dG.transpose() * rows(x, B * Tn, D, D);
  }
  Vec<T> db = dG.colwise().sum().transpose();
  Eigen::Map<Vec<T>>(db_ih, G) += db;
  Eigen::Map<Vec<T>>(db_hh, G) += db;
}

template <class T>
double softmax_cross_entropy_forward(T* probs, const T* logits, const int32_t* target, const T* weight, int N,
                                     int V) {
  double loss = 0;
  for (int n = 0; n < N; ++n) {
    if (weight[n] == T(0)) continue;
    const T* l = logits + size_t(n) * V;
    T* p = probs + size_t(n) * V;
    T mx = *std::max_element(l, l + V);
    double sum = 0;
    for (int v = 0; v < V; ++v) sum += double(p[v] = std::exp(l[v] - mx));
    for (int v = 0; v < V; ++v) p[v] = T(double(p[v]) / sum);
    // −log p[target] computed from the logits directly (no log of a rounded-to-zero probability).
    loss += double(weight[n]) * (std::log(sum) - double(l[target[n]] - mx));
  }
  return loss;
}

template <class T>
void softmax_cross_entropy_backward(T* dlogits, const T* probs, const int32_t* target, const T* weight, int N,
                                    int V, T dloss) {
  for (int n = 0; n < N; ++n) {
    if (weight[n] == T(0)) continue;
    const T s = dloss * weight[n];
    const T* p = probs + size_t(n) * V;
    T* dl = dlogits + size_t(n) * V;
    for (int v = 0; v < V; ++v) dl[v] += s * p[v];
    dl[target[n]] -= s;
  }
}

template <class T>
void expand_words_forward(T* out, const T* enc, const int32_t* word_of, int B, int W, int T_, int K) {
  for (int b = 0; b < B; ++b)
    for (int t = 0; t < T_; ++t) {
      T* o = out + (size_t(b) * T_ + t) * K;
      const int w = word_of[size_t(b) * T_ + t];
      if (w < 0) {
        std::fill(o, o + K, T(0));
      } else {
        const T* e = enc + (size_t(b) * W + w) * K;
        std::copy(e, e + K, o);
      }
    }
}

template <class T>
void expand_words_backward(T* denc, const T* dout, const int32_t* word_of, int B, int W, int T_, int K) {
  for (int b = 0; b < B; ++b)
    for (int t = 0; t < T_; ++t) {
      const int w = word_of[size_t(b) * T_ + t];
      if (w < 0) continue;
      const T* g = dout + (size_t(b) * T_ + t) * K;
      T* e = denc + (size_t(b) * W + w) * K;
      for (int k = 0; k < K; ++k) e[k] += g[k];
    }
}

#define UPPERFACE_INSTANTIATE(T)                                                                            \
  template void leaky_relu_forward<T>(T*, const T*, size_t, T);                                             \
  template void leaky_relu_backward<T>(T*, const T*, const T*, size_t, T);                                  \
  template void lstm_forward<T>(T*, T*, T*, T*, const T*, const T*, const T*, const T*, const T*, const T*, \
                                const LstmDims&);                                                           \
  template void lstm_backward<T>(T*, T*, T*, T*, T*, const T*, const T*, const T*, const T*, const T*,      \
                                 const T*, const T*, const T*, T*, T*, const LstmDims&);                    \
  template double softmax_cross_entropy_forward<T>(T*, const T*, const int32_t*, const T*, int, int);       \
  template void softmax_cross_entropy_backward<T>(T*, const T*, const int32_t*, const T*, int, int, T);     \
  template void expand_words_forward<T>(T*, const T*, const int32_t*, int, int, int, int);                  \
  template void expand_words_backward<T>(T*, const T*, const int32_t*, int, int, int, int);
UPPERFACE_INSTANTIATE(float)
UPPERFACE_INSTANTIATE(double)
#undef UPPERFACE_INSTANTIATE

}  // namespace upperface::nn

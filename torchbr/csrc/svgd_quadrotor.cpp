// SV-MPC inner loop for the planar quadrotor with a quadratic cost, one problem per task.
//
// svgd_adam runs `iterations` Adam steps (torch.optim.Adam's update and defaults) along the
// clipped SVGD direction of log p_t(U) - beta C_t(x, U) for each of N independent problems, each
// problem's P particles in a few kilobytes of per-thread scratch with the particle index
// innermost, so the loops over particles vectorise. It computes what torchbr.SVMPC's eager path
// computes (torchbr/policies/svgd/native.py), to rounding:
//   C_t    stage costs 0.5 d'Qd + 0.5 e'Re along the Euler roll-out, terminal 0.5 d'Qf d;
//   grad C by the adjoint sweep (lambda_H = Qf d_H, lambda_s = Q d_s + (df/dx)' lambda_{s+1});
//   grad log p = -S^-1 (u_s - mu_s) per step;
//   phi_i  = (1/P) sum_j k_ij [grad_j + (2/h)(x_i - x_j)],  k_ij = exp(-|x_i - x_j|^2 / h),
//            h the lower median of the P(P-1)/2 pair distances over log P, or fixed;
//   beta = 0: no motion; beta = inf: -grad C (no prior, no kernel); then the clip.
// `active` < H steps: only the first `active` inputs enter the cost (terminal cost after them),
// the rest is padding whose prior is in the given mean and precision. `paper`: the paper code's
// variant (torchbr.SVMPC(variant="paper")): h = (numpy median of all P^2 distances)^2 / log P,
// beta = inf uses -grad C / P, beta = 0 runs SVGD on the prior; its clip rule is passed apart.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <ATen/ops/scalar_tensor.h>
#include <torch/csrc/utils/pybind.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "stein.h"
#include "vector_math.h"
#include "workers.h"

namespace {

struct Settings {
  double dt, k, gravity, kw;                  // dt, dt/mass, gravity, dt/inertia
  std::vector<double> Q, R, Qf, x_ref, u_ref;  // row-major 6x6, 2x2, 6x6; 6; 2
  int64_t iterations;
  double lr, beta1, beta2, eps;
  double bandwidth;  // <= 0: median heuristic
  double max_norm;   // <= 0: no clip
  int64_t clip_rule;  // 0: clamp each coordinate; 1: rescale by the 2-norm; 2: rescale by the inf-norm
  int64_t active;     // steps in the cost; the rest of the H steps is padding
  bool paper;
  double lr_gamma;    // the learning rate of iteration it (from 1) is lr * lr_gamma^(it - 1)
  std::vector<double> schedule;  // per iteration: Adam's step size and sqrt(1 - beta2^it), from `adam_schedule`

  // Adam's per-iteration constants, the same for every problem: computed once.
  void adam_schedule() {
    schedule.resize(2 * iterations);
    for (int64_t it = 1; it <= iterations; ++it) {
      schedule[2 * (it - 1)] = lr * std::pow(lr_gamma, static_cast<double>(it - 1)) /
                               (1.0 - std::pow(beta1, static_cast<double>(it)));
      schedule[2 * it - 1] = std::sqrt(1.0 - std::pow(beta2, static_cast<double>(it)));
    }
  }
};

using torchbr::broadcast;
using torchbr::load;
using torchbr::store;
using torchbr::Vec;

template <typename T>
constexpr int64_t lanes = torchbr::Simd<T>::lanes;

// One problem's scratch. Arrays are [row][particle], rows padded to Pp, a whole number of SIMD
// vectors (the padding lanes compute harmless values that are never read back). Input rows are
// c = 2 s + j (u_s, entry j); `hist` rows are 6 s + i (x_s, coordinate i).
template <typename T>
struct Scratch {
  int64_t H, P, Pp;
  std::vector<T> u, m, v, gc, grad, step, hist, sin_th, cos_th, lam, lam_next;
  torchbr::SteinScratch<T> stein;
  Scratch(int64_t H_, int64_t P_)
      : H(H_), P(P_), Pp((P_ + lanes<T> - 1) / lanes<T> * lanes<T>),
        u(2 * H * Pp), m(2 * H * Pp), v(2 * H * Pp), gc(2 * H * Pp), grad(2 * H * Pp), step(2 * H * Pp),
        hist(6 * (H + 1) * Pp), sin_th(H * Pp), cos_th(H * Pp), lam(6 * Pp), lam_next(6 * Pp), stein(P_) {}
};

// out_i = sum_j W_ij d_j over the nonzero entries of a dim x dim W (row-major), for vectors d.
template <typename T, int dim>
inline void mat_vecs(const T* W, const Vec<T>* d, Vec<T>* out) {
  for (int i = 0; i < dim; ++i) {
    Vec<T> acc = broadcast<T>(0);
    for (int j = 0; j < dim; ++j)
      if (W[i * dim + j] != T(0)) acc += W[i * dim + j] * d[j];
    out[i] = acc;
  }
}

// Cost gradient w.gc of the roll-out from x (6) by the forward pass and the adjoint sweep.
template <typename T>
void cost_grad(const Settings& st, const T* x, Scratch<T>& w) {
  const int64_t H = st.active, Pp = w.Pp, l = lanes<T>;  // padding steps (H to w.H) are not in the cost
  const T dt = st.dt, k = st.k, dtg = st.dt * st.gravity, kw = st.kw;
  T* hist = w.hist.data();
  for (int c = 0; c < 6; ++c) std::fill(hist + c * Pp, hist + (c + 1) * Pp, x[c]);
  for (int64_t s = 0; s < H; ++s) {
    const T* cur = hist + 6 * s * Pp;
    T* nxt = hist + 6 * (s + 1) * Pp;
    const T* thrust = w.u.data() + 2 * s * Pp;
    for (int64_t p = 0; p < Pp; p += l) {
      const Vec<T> y = load(cur + p), z = load(cur + Pp + p), th = load(cur + 2 * Pp + p),
                   vy = load(cur + 3 * Pp + p), vz = load(cur + 4 * Pp + p), om = load(cur + 5 * Pp + p),
                   f = load(thrust + p), mo = load(thrust + Pp + p);
      Vec<T> sn, cs;
      torchbr::sincos<T>(th, sn, cs);
      store(w.sin_th.data() + s * Pp + p, sn);
      store(w.cos_th.data() + s * Pp + p, cs);
      store(nxt + p, y + dt * vy);
      store(nxt + Pp + p, z + dt * vz);
      store(nxt + 2 * Pp + p, th + dt * om);
      store(nxt + 3 * Pp + p, vy - k * f * sn);
      store(nxt + 4 * Pp + p, vz + k * f * cs - dtg);
      store(nxt + 5 * Pp + p, om + kw * mo);
    }
  }
  // The adjoint sweep, a SIMD vector of particles at a time with the deviations in registers.
  T Q[36], R[4], Qf[36];
  std::copy(st.Q.begin(), st.Q.end(), Q);
  std::copy(st.R.begin(), st.R.end(), R);
  std::copy(st.Qf.begin(), st.Qf.end(), Qf);
  Vec<T> x_ref[6];
  for (int c = 0; c < 6; ++c) x_ref[c] = broadcast<T>(static_cast<T>(st.x_ref[c]));
  const Vec<T> u_ref0 = broadcast<T>(static_cast<T>(st.u_ref[0])), u_ref1 = broadcast<T>(static_cast<T>(st.u_ref[1]));
  auto deviation = [&](int64_t s, int64_t p, Vec<T>* d) {
    for (int c = 0; c < 6; ++c) d[c] = load(hist + (6 * s + c) * Pp + p) - x_ref[c];
  };
  T* lam = w.lam.data();
  T* next = w.lam_next.data();
  for (int64_t p = 0; p < Pp; p += l) {  // lambda_H = Qf d_H
    Vec<T> d[6], q[6];
    deviation(H, p, d);
    mat_vecs<T, 6>(Qf, d, q);
    for (int c = 0; c < 6; ++c) store(lam + c * Pp + p, q[c]);
  }
  for (int64_t s = H - 1; s >= 0; --s) {
    const T* thrust = w.u.data() + 2 * s * Pp;
    for (int64_t p = 0; p < Pp; p += l) {
      const Vec<T> ly = load(lam + p), lz = load(lam + Pp + p), lth = load(lam + 2 * Pp + p),
                   lvy = load(lam + 3 * Pp + p), lvz = load(lam + 4 * Pp + p), lw = load(lam + 5 * Pp + p);
      const Vec<T> sn = load(w.sin_th.data() + s * Pp + p), cs = load(w.cos_th.data() + s * Pp + p),
                   f = load(thrust + p);
      Vec<T> e[2] = {f - u_ref0, load(thrust + Pp + p) - u_ref1}, re[2], d[6], q[6];
      mat_vecs<T, 2>(R, e, re);
      deviation(s, p, d);
      mat_vecs<T, 6>(Q, d, q);  // lambda_s = Q d_s + (df/dx)' lambda_{s+1}
      store(w.gc.data() + 2 * s * Pp + p, re[0] + k * (cs * lvz - sn * lvy));
      store(w.gc.data() + (2 * s + 1) * Pp + p, re[1] + kw * lw);
      store(next + p, q[0] + ly);
      store(next + Pp + p, q[1] + lz);
      store(next + 2 * Pp + p, q[2] + (lth - k * f * (cs * lvy + sn * lvz)));
      store(next + 3 * Pp + p, q[3] + (dt * ly + lvy));
      store(next + 4 * Pp + p, q[4] + (dt * lz + lvz));
      store(next + 5 * Pp + p, q[5] + (dt * lth + lw));
    }
    std::swap(lam, next);
  }
  std::fill(w.gc.begin() + 2 * H * Pp, w.gc.end(), T(0));
}

template <typename T>
void clip(const Settings& st, Scratch<T>& w) {
  if (st.max_norm <= 0) return;
  const int64_t D = 2 * w.H, Pp = w.Pp;
  const T c = static_cast<T>(st.max_norm);
  T* step = w.step.data();
  if (st.clip_rule == 0) {
    for (int64_t i = 0; i < D * Pp; ++i) step[i] = std::min(std::max(step[i], -c), c);
    return;
  }
  T* length = w.stein.rowsum.data();  // free after the Stein direction
  std::fill(length, length + Pp, T(0));
  if (st.clip_rule == 1) {
    for (int64_t d = 0; d < D; ++d)
      for (int64_t p = 0; p < Pp; ++p) length[p] += step[d * Pp + p] * step[d * Pp + p];
    for (int64_t p = 0; p < Pp; ++p) length[p] = std::sqrt(length[p]);
  } else {
    for (int64_t d = 0; d < D; ++d)
      for (int64_t p = 0; p < Pp; ++p) length[p] = std::max(length[p], std::abs(step[d * Pp + p]));
  }
  for (int64_t p = 0; p < Pp; ++p) length[p] = c / std::max(length[p], c);
  for (int64_t d = 0; d < D; ++d)
    for (int64_t p = 0; p < Pp; ++p) step[d * Pp + p] *= length[p];
}

// One problem: particles U (P, H, 2) from x (6) at inverse temperature beta, into out (P, H, 2).
template <typename T>
void solve_one(const Settings& st, const T* U, const T* x, double beta, const T* mean, const T* prec, T* out,
               Scratch<T>& w) {
  const int64_t H = w.H, P = w.P, Pp = w.Pp, D = 2 * H, l = lanes<T>;
  std::fill(w.u.begin(), w.u.end(), T(0));
  for (int64_t p = 0; p < P; ++p)
    for (int64_t d = 0; d < D; ++d) w.u[d * Pp + p] = U[p * D + d];
  if (beta != 0.0 || st.paper) {
    const bool infinite = std::isinf(beta);
    const T inf_scale = st.paper ? T(1) / static_cast<T>(P) : T(1);
    const T b = infinite ? T(0) : static_cast<T>(beta);
    std::fill(w.m.begin(), w.m.end(), T(0));
    std::fill(w.v.begin(), w.v.end(), T(0));
    const T one_minus_b1 = static_cast<T>(1.0 - st.beta1), b2 = static_cast<T>(st.beta2),
            one_minus_b2 = static_cast<T>(1.0 - st.beta2), eps = static_cast<T>(st.eps);
    T *u = w.u.data(), *m = w.m.data(), *v = w.v.data(), *step = w.step.data(), *gc = w.gc.data(),
      *grad = w.grad.data();
    for (int64_t it = 1; it <= st.iterations; ++it) {
      cost_grad(st, x, w);
      if (infinite) {
        for (int64_t i = 0; i < D * Pp; ++i) step[i] = -gc[i] * inf_scale;
      } else {
        for (int64_t s = 0; s < H; ++s) {
          const T* S = prec + 4 * s;
          const T mu0 = mean[2 * s], mu1 = mean[2 * s + 1];
          for (int64_t p = 0; p < Pp; p += l) {
            const int64_t i0 = 2 * s * Pp + p, i1 = i0 + Pp;
            const Vec<T> d0 = load(u + i0) - mu0, d1 = load(u + i1) - mu1;
            store(grad + i0, -(d0 * S[0] + d1 * S[2]) - b * load(gc + i0));
            store(grad + i1, -(d0 * S[1] + d1 * S[3]) - b * load(gc + i1));
          }
        }
        torchbr::stein<T>(u, grad, step, D, Pp, st.bandwidth, st.paper, w.stein);
      }
      clip(st, w);
      const T step_size = static_cast<T>(st.schedule[2 * (it - 1)]), bias2_sqrt = static_cast<T>(st.schedule[2 * it - 1]);
      for (int64_t i = 0; i < D * Pp; ++i) {
        const T g = -step[i];
        m[i] += one_minus_b1 * (g - m[i]);
        v[i] = v[i] * b2 + one_minus_b2 * g * g;
        u[i] -= step_size * m[i] / (std::sqrt(v[i]) / bias2_sqrt + eps);
      }
    }
  }
  for (int64_t p = 0; p < P; ++p)
    for (int64_t d = 0; d < D; ++d) out[p * D + d] = w.u[d * Pp + p];
}

// All N problems, taken one at a time by `threads` threads (workers.h).
template <typename T>
void solve_all(const Settings& st, const at::Tensor& U, const at::Tensor& x, const at::Tensor& beta,
               const at::Tensor& mean, const at::Tensor& prec, at::Tensor& out, int64_t threads) {
  const int64_t N = U.size(0), P = U.size(1), H = U.size(2);
  const T* Up = U.data_ptr<T>();
  const T* xp = x.data_ptr<T>();
  const double* bp = beta.data_ptr<double>();
  const T* mp = mean.data_ptr<T>();
  const T* sp = prec.data_ptr<T>();
  T* op = out.data_ptr<T>();
  auto scratch = [&] { return Scratch<T>(H, P); };
  torchbr::parallel_pieces(N, 1, threads, scratch, [&](Scratch<T>& w, int64_t n, int64_t) {
    solve_one<T>(st, Up + n * P * H * 2, xp + n * 6, bp[n], mp, sp, op + n * P * H * 2, w);
  });
}

at::Tensor svgd_adam(at::Tensor U, at::Tensor x, at::Tensor beta, at::Tensor mean,
                        at::Tensor prec, std::vector<double> dynamics, std::vector<double> Q,
                        std::vector<double> R, std::vector<double> Qf, std::vector<double> x_ref,
                        std::vector<double> u_ref, int64_t iterations, double lr, double beta1, double beta2,
                        double eps, double bandwidth, double max_norm, int64_t clip_rule, int64_t active,
                        bool paper, double lr_gamma, int64_t threads) {
  TORCH_CHECK(U.dim() == 4 && U.size(3) == 2, "U: expected (N, P, H, 2), got ", U.sizes());
  TORCH_CHECK(U.device().is_cpu(), "U: the native kernel runs on the CPU");
  const int64_t N = U.size(0), H = U.size(2);
  TORCH_CHECK(x.sizes() == at::IntArrayRef({N, 6}), "x: expected (", N, ", 6), got ", x.sizes());
  TORCH_CHECK(beta.sizes() == at::IntArrayRef({N}), "beta: expected (", N, "), got ", beta.sizes());
  TORCH_CHECK(mean.sizes() == at::IntArrayRef({H, 2}), "prior mean: expected (", H, ", 2), got ", mean.sizes());
  TORCH_CHECK(prec.sizes() == at::IntArrayRef({H, 2, 2}), "prior precision: expected (", H, ", 2, 2), got ",
              prec.sizes());
  TORCH_CHECK(active >= 1 && active <= H, "active: expected 1 to ", H, " steps, got ", active);
  TORCH_CHECK(clip_rule >= 0 && clip_rule <= 2, "clip_rule: expected 0, 1 or 2, got ", clip_rule);
  TORCH_CHECK(dynamics.size() == 4 && Q.size() == 36 && R.size() == 4 && Qf.size() == 36 && x_ref.size() == 6 &&
                  u_ref.size() == 2,
              "settings: expected 4 dynamics constants, Q 36, R 4, Qf 36, x_ref 6 and u_ref 2 entries");
  Settings st{dynamics[0], dynamics[1], dynamics[2], dynamics[3], Q, R, Qf, x_ref, u_ref, iterations, lr,
              beta1, beta2, eps, bandwidth, max_norm, clip_rule, active, paper, lr_gamma};
  st.adam_schedule();
  U = U.contiguous();
  x = x.to(U.dtype()).contiguous();
  beta = beta.to(at::kDouble).contiguous();
  mean = mean.to(U.dtype()).contiguous();
  prec = prec.to(U.dtype()).contiguous();
  auto out = at::empty_like(U);
  AT_DISPATCH_FLOATING_TYPES(U.scalar_type(), "svgd_adam", [&] {
    solve_all<scalar_t>(st, U, x, beta, mean, prec, out, threads);
  });
  return out;
}

// (sin x, cos x, exp(-|x|), log|x|) by the kernels' vector routines (vector_math.h), for the tests.
std::vector<at::Tensor> vector_math(at::Tensor x) {
  x = x.contiguous();
  std::vector<at::Tensor> outs{at::empty_like(x), at::empty_like(x), at::empty_like(x), at::empty_like(x)};
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "vector_math", [&] {
    constexpr int64_t l = lanes<scalar_t>;
    const int64_t n = x.numel();
    std::vector<scalar_t> in(n + l, scalar_t(1)), out(4 * (n + l));
    std::copy(x.data_ptr<scalar_t>(), x.data_ptr<scalar_t>() + n, in.begin());
    for (int64_t i = 0; i < n; i += l) {
      Vec<scalar_t> sv, cv;
      const Vec<scalar_t> v = load(in.data() + i), a = v < 0 ? -v : v;
      torchbr::sincos<scalar_t>(v, sv, cv);
      const Vec<scalar_t> values[4] = {sv, cv, torchbr::exp_nonpositive<scalar_t>(-a),
                                       torchbr::log_positive<scalar_t>(a)};
      for (int k = 0; k < 4; ++k) store(out.data() + k * (n + l) + i, values[k]);
    }
    for (int k = 0; k < 4; ++k)
      std::copy(out.begin() + k * (n + l), out.begin() + k * (n + l) + n, outs[k].data_ptr<scalar_t>());
  });
  return outs;
}

// The kernel's cost gradient dC/dU (P, H, 2) of particles U (P, H, 2) from x (6), its first
// `active` steps in the cost (float64), for the tests: its copy of the dynamics and adjoint.
at::Tensor cost_gradient(at::Tensor U, at::Tensor x, std::vector<double> dynamics, std::vector<double> Q,
                            std::vector<double> R, std::vector<double> Qf, std::vector<double> x_ref,
                            std::vector<double> u_ref, int64_t active) {
  TORCH_CHECK(U.dim() == 3 && U.size(2) == 2 && U.scalar_type() == at::kDouble, "U: expected (P, H, 2) float64");
  const int64_t P = U.size(0), H = U.size(1);
  TORCH_CHECK(active >= 1 && active <= H, "active: expected 1 to ", H, " steps, got ", active);
  Settings st{dynamics[0], dynamics[1], dynamics[2], dynamics[3], Q, R, Qf, x_ref, u_ref, 0, 0.0, 0.0, 0.0, 0.0, 0.0,
              0.0, 0, active, false, 1.0};
  Scratch<double> w(H, P);
  U = U.contiguous();
  x = x.to(at::kDouble).contiguous();
  const double* up = U.data_ptr<double>();
  std::fill(w.u.begin(), w.u.end(), 0.0);
  for (int64_t p = 0; p < P; ++p)
    for (int64_t d = 0; d < 2 * H; ++d) w.u[d * w.Pp + p] = up[p * 2 * H + d];
  cost_grad<double>(st, x.data_ptr<double>(), w);
  auto out = at::empty_like(U);
  double* op = out.data_ptr<double>();
  for (int64_t p = 0; p < P; ++p)
    for (int64_t d = 0; d < 2 * H; ++d) op[p * 2 * H + d] = w.gc[d * w.Pp + p];
  return out;
}

// The lower median of x (>= 0) by the kernel's radix select, for the tests.
at::Tensor lower_median(at::Tensor x) {
  x = x.contiguous();
  TORCH_CHECK(x.numel() > 0, "x: expected at least one value");
  at::Tensor out;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "lower_median", [&] {
    std::vector<typename torchbr::Simd<scalar_t>::Bits> bits(x.numel());
    std::memcpy(bits.data(), x.data_ptr<scalar_t>(), x.numel() * sizeof(scalar_t));
    out = at::scalar_tensor(torchbr::smallest<scalar_t>(bits.data(), x.numel(), (x.numel() - 1) / 2), x.options());
  });
  return out;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("svgd_adam", &svgd_adam, "SV-MPC Adam loop for the planar quadrotor (see the file's header)",
        py::call_guard<py::gil_scoped_release>());
  m.def("lower_median", &lower_median, "the lower median of x >= 0 by the kernel's radix select");
  m.def("cost_gradient", &cost_gradient, "the kernel's cost gradient of particles (P, H, 2) from x (6)");
  m.def("vector_math", &vector_math, "(sin x, cos x, exp(-|x|), log|x|) by the kernels' vector routines");
}

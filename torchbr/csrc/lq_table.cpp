// Exact LQBR tables in one call: for every β of a grid, the soft Riccati recursion, the offline
// closed loop's moments and cost, and the adjoint weight G with J_on = J_off + tr(G Σ_e).
//
// It computes what torchbr.policies.riccati.soft_riccati, LinearGaussianPolicy.moments,
// analytic.moments_cost and analytic.error_cost_weight compute, in the same order of operations
// (float64, row-major small matrices), one β per task over torch's thread pool. No sum crosses
// β, so results do not depend on the thread count.
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <torch/csrc/utils/pybind.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "workers.h"

namespace {

// c (r×q) = op(a) op(b); a is r×k (or k×r with ta), b is k×q (or q×k with tb). c must not alias a or b.
void mul(const double* a, const double* b, double* c, int r, int k, int q, bool ta = false, bool tb = false) {
  for (int i = 0; i < r; ++i)
    for (int j = 0; j < q; ++j) {
      double s = 0.0;
      for (int l = 0; l < k; ++l) s += (ta ? a[l * r + i] : a[i * k + l]) * (tb ? b[j * k + l] : b[l * q + j]);
      c[i * q + j] = s;
    }
}

void add_to(double* a, const double* b, int size, double scale = 1.0) {
  for (int i = 0; i < size; ++i) a[i] += scale * b[i];
}

void copy(const double* a, double* b, int size) { std::copy(a, a + size, b); }

void scale(double* a, int size, double factor) {
  for (int i = 0; i < size; ++i) a[i] *= factor;
}

void symmetrize(double* a, int k) {
  for (int i = 0; i < k; ++i)
    for (int j = 0; j < i; ++j) a[i * k + j] = a[j * k + i] = 0.5 * (a[i * k + j] + a[j * k + i]);
}

void set_eye(double* a, int k) {
  std::fill(a, a + k * k, 0.0);
  for (int i = 0; i < k; ++i) a[i * k + i] = 1.0;
}

// Lower Cholesky factor L of a (k×k); false if a is not positive definite.
bool cholesky(const double* a, double* L, int k) {
  std::fill(L, L + k * k, 0.0);
  for (int j = 0; j < k; ++j) {
    double d = a[j * k + j];
    for (int l = 0; l < j; ++l) d -= L[j * k + l] * L[j * k + l];
    if (!(d > 0.0)) return false;
    L[j * k + j] = std::sqrt(d);
    for (int i = j + 1; i < k; ++i) {
      double s = a[i * k + j];
      for (int l = 0; l < j; ++l) s -= L[i * k + l] * L[j * k + l];
      L[i * k + j] = s / L[j * k + j];
    }
  }
  return true;
}

// x (k×q) ← (L Lᵀ)⁻¹ x, in place.
void chol_solve(const double* L, double* x, int k, int q) {
  for (int c = 0; c < q; ++c) {
    for (int i = 0; i < k; ++i) {
      double s = x[i * q + c];
      for (int l = 0; l < i; ++l) s -= L[i * k + l] * x[l * q + c];
      x[i * q + c] = s / L[i * k + i];
    }
    for (int i = k - 1; i >= 0; --i) {
      double s = x[i * q + c];
      for (int l = i + 1; l < k; ++l) s -= L[l * k + i] * x[l * q + c];
      x[i * q + c] = s / L[i * k + i];
    }
  }
}

double half_quad_dev(const double* v, const double* ref, const double* W, int k) {  // ½(v−r)ᵀW(v−r)
  double s = 0.0;
  for (int i = 0; i < k; ++i)
    for (int j = 0; j < k; ++j) s += (v[i] - ref[i]) * W[i * k + j] * (v[j] - ref[j]);
  return 0.5 * s;
}

double half_trace(const double* W, const double* C, int k) {  // ½ tr(W C) = ½ Σ W∘C, both symmetric
  double s = 0.0;
  for (int i = 0; i < k * k; ++i) s += W[i] * C[i];
  return 0.5 * s;
}

struct Problem {
  int n, m, T;
  const double *A, *B, *Q, *R, *Qf, *x_ref, *u_ref, *mu, *S, *S_tril, *m0, *C0;
};

// One task's memory: scratch matrices of (max(n, m))² each, and the gains of every step.
struct Workspace {
  int size;
  std::vector<double> store;
  std::vector<double> K, eta, sigma;  // (T, m, n), (T, m), (T, m, m)
  Workspace(const Problem& p, int count)
      : size(std::max(p.n, p.m) * std::max(p.n, p.m)),
        store(size * count),
        K(p.T * p.m * p.n),
        eta(p.T * p.m),
        sigma(p.T * p.m * p.m) {}
  double* operator[](int i) { return store.data() + i * size; }
};

constexpr int kScratch = 16;

// The Gibbs tilt of N(μ, S) by exp(−β(½uᵀMu + gᵀu)): its gain G and covariance Σ, as in
// distributions.gaussian_gibbs (G = βL(I + βLᵀML)⁻¹Lᵀ for β ≤ 1, else N − τN(S + τN)⁻¹N, N = M⁻¹).
bool gibbs(int m, const double* M, double beta, const double* S, const double* L, double* gain, double* cov,
           Workspace& w) {
  double *t1 = w[10], *t2 = w[11], *t3 = w[12], *t4 = w[13];
  if (beta <= 1.0) {
    mul(L, M, t1, m, m, m, true);
    mul(t1, L, t2, m, m, m);  // LᵀML
    set_eye(t1, m);
    add_to(t1, t2, m * m, beta);
    if (!cholesky(t1, t3, m)) return false;
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < m; ++j) t4[i * m + j] = L[j * m + i];  // Lᵀ
    chol_solve(t3, t4, m, m);
    mul(L, t4, cov, m, m, m);
    symmetrize(cov, m);
    copy(cov, gain, m * m);
    scale(gain, m * m, beta);
    return true;
  }
  const double tau = std::isinf(beta) ? 0.0 : 1.0 / beta;
  if (!cholesky(M, t1, m)) return false;
  set_eye(t2, m);
  chol_solve(t1, t2, m, m);  // N
  copy(S, t3, m * m);
  add_to(t3, t2, m * m, tau);
  symmetrize(t3, m);
  if (!cholesky(t3, t1, m)) return false;
  copy(t2, t4, m * m);
  chol_solve(t1, t4, m, m);  // Z⁻¹N
  mul(t2, t4, gain, m, m, m);
  scale(gain, m * m, -tau);
  add_to(gain, t2, m * m);
  symmetrize(gain, m);
  copy(gain, cov, m * m);
  scale(cov, m * m, tau);
  return true;
}

// The soft Riccati recursion backwards from P_T = Q_f, b_T = −Q_f x_r (policies.riccati.soft_riccati).
bool soft_riccati(const Problem& p, double beta, Workspace& w) {
  const int n = p.n, m = p.m;
  double *P = w[0], *b = w[1], *BtP = w[2], *M = w[3], *F = w[4], *g = w[5], *gain = w[6], *Mmu = w[7];
  double *P_next = w[8], *t = w[9];
  copy(p.Qf, P, n * n);
  mul(p.Qf, p.x_ref, b, n, n, 1);
  scale(b, n, -1.0);
  bool ok = true;
  for (int s = p.T - 1; s >= 0; --s) {
    double *K = w.K.data() + s * m * n, *eta = w.eta.data() + s * m, *cov = w.sigma.data() + s * m * m;
    const double* mu = p.mu + s * m;
    mul(p.B, P, BtP, m, n, n, true);
    mul(BtP, p.B, M, m, n, m);
    add_to(M, p.R, m * m);
    symmetrize(M, m);
    mul(BtP, p.A, F, m, n, n);
    for (int i = 0; i < m; ++i) {
      double v = 0.0;
      for (int j = 0; j < n; ++j) v += p.B[j * m + i] * b[j];
      for (int j = 0; j < m; ++j) v -= p.R[i * m + j] * p.u_ref[j];
      g[i] = v;
    }
    ok = gibbs(m, M, beta, p.S + s * m * m, p.S_tril + s * m * m, gain, cov, w) && ok;
    mul(M, mu, Mmu, m, m, 1);
    for (int i = 0; i < m; ++i) {
      double ff = 0.0, tilt = 0.0;
      for (int j = 0; j < m; ++j) {
        ff -= gain[i * m + j] * g[j];
        tilt += gain[i * m + j] * Mmu[j];
      }
      eta[i] = std::isinf(beta) ? ff : ff + mu[i] - tilt;
    }
    mul(gain, F, K, m, m, n);
    scale(K, m * n, -1.0);
    mul(p.A, P, t, n, n, n, true);
    mul(t, p.A, P_next, n, n, n);
    add_to(P_next, p.Q, n * n);
    mul(F, K, t, n, m, n, true);
    add_to(P_next, t, n * n);
    symmetrize(P_next, n);
    for (int i = 0; i < n; ++i) {
      double v = 0.0;
      for (int j = 0; j < n; ++j) v += -p.Q[i * n + j] * p.x_ref[j] + p.A[j * n + i] * b[j];
      for (int j = 0; j < m; ++j) v += F[j * n + i] * eta[j];
      t[i] = v;
    }
    copy(t, b, n);
    copy(P_next, P, n * n);
  }
  return ok;
}

// E[Σ_t c_t + c_T] of the offline loop from its moments (LinearGaussianPolicy.moments, analytic.moments_cost).
double offline_cost(const Problem& p, Workspace& w) {
  const int n = p.n, m = p.m;
  double *mean = w[0], *C = w[1], *u_mean = w[2], *u_cov = w[3], *cross = w[4], *next = w[5], *t1 = w[6];
  double *t2 = w[7], *next_mean = w[8];
  copy(p.m0, mean, n);
  copy(p.C0, C, n * n);
  double cost = 0.0;
  for (int s = 0; s < p.T; ++s) {
    const double* K = w.K.data() + s * m * n;
    mul(K, mean, u_mean, m, n, 1);
    add_to(u_mean, w.eta.data() + s * m, m);
    mul(K, C, t1, m, n, n);
    mul(t1, K, u_cov, m, n, m, false, true);
    add_to(u_cov, w.sigma.data() + s * m * m, m * m);
    symmetrize(u_cov, m);
    cost += half_quad_dev(mean, p.x_ref, p.Q, n) + half_trace(p.Q, C, n);
    cost += half_quad_dev(u_mean, p.u_ref, p.R, m) + half_trace(p.R, u_cov, m);
    mul(C, K, cross, n, n, m, false, true);
    mul(p.A, mean, next_mean, n, n, 1);
    mul(p.B, u_mean, t1, n, m, 1);
    add_to(next_mean, t1, n);
    mul(p.A, C, t1, n, n, n);
    mul(t1, p.A, next, n, n, n, false, true);
    mul(p.A, cross, t1, n, n, m);
    mul(t1, p.B, t2, n, m, n, false, true);
    add_to(next, t2, n * n);
    mul(p.B, cross, t1, n, m, n, false, true);
    mul(t1, p.A, t2, n, n, n, false, true);
    add_to(next, t2, n * n);
    mul(p.B, u_cov, t1, n, m, m);
    mul(t1, p.B, t2, n, m, n, false, true);
    add_to(next, t2, n * n);
    symmetrize(next, n);
    copy(next_mean, mean, n);
    copy(next, C, n * n);
  }
  return cost + half_quad_dev(mean, p.x_ref, p.Qf, n) + half_trace(p.Qf, C, n);
}

// G = Σ_t K_tᵀ(½R + BᵀV_{t+1}B)K_t by the adjoint pass (analytic.error_cost_weight), into G (n×n).
void error_weight(const Problem& p, Workspace& w, double* G) {
  const int n = p.n, m = p.m;
  double *V = w[0], *halfR = w[1], *KRK = w[2], *BK = w[3], *Phi = w[4], *next = w[5], *t1 = w[6], *t2 = w[7];
  copy(p.Qf, V, n * n);
  scale(V, n * n, 0.5);
  copy(p.R, halfR, m * m);
  scale(halfR, m * m, 0.5);
  std::fill(G, G + n * n, 0.0);
  for (int s = p.T - 1; s >= 0; --s) {
    const double* K = w.K.data() + s * m * n;
    mul(K, halfR, t1, n, m, m, true);
    mul(t1, K, KRK, n, m, n);
    mul(p.B, K, BK, n, m, n);
    add_to(G, KRK, n * n);
    mul(BK, V, t1, n, n, n, true);
    mul(t1, BK, t2, n, n, n);
    add_to(G, t2, n * n);
    copy(p.A, Phi, n * n);
    add_to(Phi, BK, n * n);
    copy(p.Q, next, n * n);
    scale(next, n * n, 0.5);
    add_to(next, KRK, n * n);
    mul(Phi, V, t1, n, n, n, true);
    mul(t1, Phi, t2, n, n, n);
    add_to(next, t2, n * n);
    copy(next, V, n * n);
  }
}

}  // namespace

// (J_off (B,), G (B, n, n), ok (B,) bool) for betas (B,), all inputs float64 and contiguous.
std::vector<at::Tensor> lq_table(at::Tensor A, at::Tensor B, at::Tensor Q, at::Tensor R,
                                    at::Tensor Qf, at::Tensor x_ref, at::Tensor u_ref, at::Tensor mu,
                                    at::Tensor S, at::Tensor S_tril, at::Tensor m0, at::Tensor C0,
                                    at::Tensor beta) {
  for (const auto& t : {A, B, Q, R, Qf, x_ref, u_ref, mu, S, S_tril, m0, C0, beta})
    TORCH_CHECK(t.scalar_type() == at::kDouble && t.is_contiguous() && t.device().is_cpu(),
                "lq_table: expected contiguous float64 CPU tensors");
  const int n = A.size(0), m = B.size(1), T = mu.size(0);
  const int64_t count = beta.size(0);
  Problem p{n, m, T, A.data_ptr<double>(), B.data_ptr<double>(), Q.data_ptr<double>(), R.data_ptr<double>(),
            Qf.data_ptr<double>(), x_ref.data_ptr<double>(), u_ref.data_ptr<double>(), mu.data_ptr<double>(),
            S.data_ptr<double>(), S_tril.data_ptr<double>(), m0.data_ptr<double>(), C0.data_ptr<double>()};
  auto offline = at::empty({count}, beta.options());
  auto G = at::empty({count, n, n}, beta.options());
  auto ok = at::empty({count}, beta.options().dtype(at::kBool));
  const double* betas = beta.data_ptr<double>();
  double *off = offline.data_ptr<double>(), *Gp = G.data_ptr<double>();
  bool* okp = ok.data_ptr<bool>();
  auto scratch = [&] { return Workspace(p, kScratch); };
  torchbr::parallel_pieces(count, 16, at::get_num_threads(), scratch, [&](Workspace& w, int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      okp[i] = soft_riccati(p, betas[i], w);
      off[i] = offline_cost(p, w);
      error_weight(p, w, Gp + i * n * n);
    }
  });
  return {offline, G, ok};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, module) {
  module.def("lq_table", &lq_table, "offline costs, error weights G and success flags of an LQBR β grid");
}

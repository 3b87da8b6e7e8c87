// The Stein direction of SVGD for N independent problems of P particles in D coordinates, the
// operator the compiled SV-MPC engine calls inside its graph on the CPU (stein.h has the math).
// Each problem is copied into per-thread scratch with the particle index innermost, so the
// O(P^2 D) loops vectorise, and large calls spread the problems over torch's thread count (threads
// of their own, workers.h). Inputs may have any strides (the compiled engine passes particles
// stored coordinate-first, (D, N, P)); the output has x's.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty_like.h>
#include <torch/csrc/utils/pybind.h>

#include <vector>

#include "stein.h"
#include "workers.h"

namespace {

// Element (n, p, d) of a tensor `t` (N, P, D) with strides s.
template <typename T>
inline T& at3(T* t, const int64_t* s, int64_t n, int64_t p, int64_t d) {
  return t[n * s[0] + p * s[1] + d * s[2]];
}

template <typename T>
void directions(const at::Tensor& x, const at::Tensor& grad, at::Tensor& out, double bandwidth, bool paper) {
  const int64_t N = x.size(0), P = x.size(1), D = x.size(2);
  const T *xp = x.data_ptr<T>(), *gp = grad.data_ptr<T>();
  T* op = out.data_ptr<T>();
  const int64_t *sx = x.strides().data(), *sg = grad.strides().data(), *so = out.strides().data();
  // Stored coordinate-first with whole SIMD vectors of particles: each problem's rows are used
  // where they lie, nothing copied.
  const bool in_place = P % torchbr::Simd<T>::lanes == 0 && sx[1] == 1 && sg[1] == 1 && so[1] == 1 &&
                        sx[2] == sg[2] && sx[2] == so[2] && sx[0] == sg[0] && sx[0] == so[0];
  auto range = [&](int64_t begin, int64_t end) {
    torchbr::SteinScratch<T> w(P);
    const int64_t Pp = w.Pp;
    if (in_place) {
      for (int64_t n = begin; n < end; ++n)
        torchbr::stein<T>(xp + n * sx[0], gp + n * sx[0], op + n * sx[0], D, sx[2], bandwidth, paper, w);
      return;
    }
    std::vector<T> xs(D * Pp, T(0)), gs(D * Pp, T(0)), step(D * Pp);
    for (int64_t n = begin; n < end; ++n) {
      for (int64_t d = 0; d < D; ++d)
        for (int64_t p = 0; p < P; ++p) {
          xs[d * Pp + p] = at3(xp, sx, n, p, d);
          gs[d * Pp + p] = at3(gp, sg, n, p, d);
        }
      torchbr::stein<T>(xs.data(), gs.data(), step.data(), D, Pp, bandwidth, paper, w);
      for (int64_t d = 0; d < D; ++d)
        for (int64_t p = 0; p < P; ++p) at3(op, so, n, p, d) = step[d * Pp + p];
    }
  };
  // torch's thread count where the work pays for starting threads (tens of microseconds each)
  const int64_t threads = N * P * P * D >= (int64_t(1) << 20) ? at::get_num_threads() : 1;
  torchbr::parallel_pieces(N, (N + threads - 1) / threads, threads, [] { return 0; },
                           [&](int, int64_t begin, int64_t end) { range(begin, end); });
}

// phi (N, P, D) from particles x and log-target gradients grad (N, P, D); bandwidth <= 0 takes
// the median rule (paper: the paper code's).
at::Tensor stein_direction(at::Tensor x, at::Tensor grad, double bandwidth, bool paper) {
  TORCH_CHECK(x.dim() == 3, "x: expected (N, P, D), got ", x.sizes());
  TORCH_CHECK(grad.sizes() == x.sizes(), "grad: expected x's shape ", x.sizes(), ", got ", grad.sizes());
  TORCH_CHECK(x.device().is_cpu() && grad.device().is_cpu(), "x, grad: the Stein operator runs on the CPU");
  TORCH_CHECK(x.is_non_overlapping_and_dense(), "x: expected a dense tensor (any order of its dims)");
  grad = grad.to(x.dtype());
  auto out = at::empty_like(x);  // x's strides
  if (x.numel() == 0) return out;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "stein_direction", [&] {
    directions<scalar_t>(x, grad, out, bandwidth, paper);
  });
  return out;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("stein_direction", &stein_direction, "SVGD directions of (N, P, D) particles (see stein.h)",
        py::call_guard<py::gil_scoped_release>());
}

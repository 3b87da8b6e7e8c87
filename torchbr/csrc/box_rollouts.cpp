// Prior roll-outs of the planar single integrator among boxes (torchbr.systems.BoxWorkspace)
// with counter-based Gaussian inputs, a vector of roll-outs at a time.
//
// Roll-out i of a batch starts at `start` and, at step t, moves by u = stddev_t * (z_x, z_y), the
// Box-Muller normals of the Threefry-2x32-20 words of counter (i, first + t) under `key`
// (torchbr/threefry.py), until it reaches the goal, crashes or runs out of steps; each step is
// BoxWorkspace.step_components: the segment p -> p + u against the goal, the obstacles and the
// workspace's bounds, by the slab method. Each lane of a vector holds a roll-out at its own step
// and takes the next roll-out when its own is absorbed. Only which roll-outs reach the goal is
// kept. It computes what torchbr.experiments.double_slit's eager
// step computes, to float rounding (log, sin and cos are the vector routines of vector_math.h).
#include <ATen/Dispatch.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/zeros.h>
#include <torch/csrc/utils/pybind.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "vector_math.h"
#include "workers.h"

namespace {

using torchbr::broadcast;
using torchbr::Simd;
using torchbr::Vec;

template <typename T>
constexpr int lanes = Simd<T>::lanes;

// The uint32 words of one vector of roll-outs.
template <typename T>
using Words = typename Simd<T>::W;

template <typename T>
struct Scene {
  std::vector<T> boxes;  // K obstacles (x_lo, y_lo, x_hi, y_hi)
  T goal[4], lo, hi;
  bool endpoint;  // goal_rule "endpoint", else "segment"
};

// Threefry-2x32 with 20 rounds of counters (c0, c1) under key (k0, k1).
template <typename T>
inline void threefry(std::uint32_t k0, std::uint32_t k1, Words<T> c0, Words<T> c1, Words<T>& x0, Words<T>& x1) {
  static constexpr int rotations[8] = {13, 15, 26, 6, 17, 29, 16, 24};
  const std::uint32_t ks[3] = {k0, k1, k0 ^ k1 ^ 0x1BD11BDAu};
  x0 = c0 + ks[0];
  x1 = c1 + ks[1];
  for (int r = 0; r < 20; ++r) {
    x0 += x1;
    x1 = ((x1 << rotations[r % 8]) | (x1 >> (32 - rotations[r % 8]))) ^ x0;
    if (r % 4 == 3) {
      const int i = r / 4 + 1;
      x0 += ks[i % 3];
      x1 += ks[(i + 1) % 3] + std::uint32_t(i);
    }
  }
}

// The parameters (near, far) between which p + s d lies in [lo, hi] along one axis.
template <typename T>
inline void slab(Vec<T> p, Vec<T> d, T lo, T hi, Vec<T>& near, Vec<T>& far) {
  const T inf = std::numeric_limits<T>::infinity();
  const auto flat = d == T(0);
  const Vec<T> safe = flat ? broadcast<T>(1) : d;
  const Vec<T> t1 = (lo - p) / safe, t2 = (hi - p) / safe;
  const auto inside = (p >= lo) & (p <= hi);
  near = flat ? (inside ? broadcast<T>(-inf) : broadcast<T>(inf)) : (t1 < t2 ? t1 : t2);
  far = flat ? (inside ? broadcast<T>(inf) : broadcast<T>(-inf)) : (t1 > t2 ? t1 : t2);
}

// The first s in [0, 1] with p + s d in the closed box b; inf if none.
template <typename T>
inline Vec<T> box_entry(Vec<T> px, Vec<T> py, Vec<T> dx, Vec<T> dy, const T* b) {
  Vec<T> nx, fx, ny, fy;
  slab<T>(px, dx, b[0], b[2], nx, fx);
  slab<T>(py, dy, b[1], b[3], ny, fy);
  Vec<T> enter = nx > ny ? nx : ny;
  enter = enter < T(0) ? broadcast<T>(0) : enter;
  const Vec<T> leave = fx < fy ? fx : fy;
  return (enter <= leave) & (enter <= T(1)) ? enter : broadcast<T>(std::numeric_limits<T>::infinity());
}

// The largest s <= 1 with p + s d in [lo, hi] along one axis.
template <typename T>
inline Vec<T> exit_parameter(Vec<T> p, Vec<T> d, T lo, T hi) {
  const T inf = std::numeric_limits<T>::infinity();
  const Vec<T> up = d > T(0) ? (hi - p) / (d > T(0) ? d : broadcast<T>(1)) : broadcast<T>(inf);
  const Vec<T> down = d < T(0) ? (lo - p) / (d < T(0) ? d : broadcast<T>(-1)) : broadcast<T>(inf);
  const Vec<T> out = up < down ? up : down;
  return out > T(1) ? broadcast<T>(1) : out;
}

// Roll-outs begin .. end - 1 of a batch: 1 where one reached the goal, into `reached`. Each lane
// holds one roll-out at its own step; a lane whose roll-out is absorbed or out of steps takes the
// next one, so no lane idles while roll-outs remain.
template <typename T>
void rollout_range(const Scene<T>& sc, const T* start, const T* stddev, std::uint32_t steps, std::uint32_t k0,
                   std::uint32_t k1, std::uint32_t counter0, std::int64_t begin, std::int64_t end,
                   std::uint8_t* reached) {
  using I = typename Simd<T>::I;
  using W = Words<T>;
  const T inf = std::numeric_limits<T>::infinity(), scale = T(1) / T(4294967296.0);
  const T two_pi = T(6.28318530717958647692);
  const std::int64_t K = std::int64_t(sc.boxes.size()) / 4;
  Vec<T> px = broadcast<T>(start[0]), py = broadcast<T>(start[1]), sx, sy;
  W ids = W{}, t = W{};
  bool live[lanes<T>];
  std::int64_t next = begin;
  for (int l = 0; l < lanes<T>; ++l) {
    live[l] = next < end;
    ids[l] = std::uint32_t(live[l] ? next++ : begin);
  }
  for (bool any = begin < end; any;) {
    for (int l = 0; l < lanes<T>; ++l) sx[l] = stddev[2 * t[l]], sy[l] = stddev[2 * t[l] + 1];
    W w0, w1;
    threefry<T>(k0, k1, ids, t + counter0, w0, w1);
    const Vec<T> u1 = (__builtin_convertvector(w0, Vec<T>) + T(0.5)) * scale;
    const Vec<T> u2 = (__builtin_convertvector(w1, Vec<T>) + T(0.5)) * scale;
    Vec<T> radius = T(-2) * torchbr::log_positive<T>(u1);
    for (int l = 0; l < lanes<T>; ++l) radius[l] = std::sqrt(radius[l]);  // vectorised (no errno)
    Vec<T> s, c;
    torchbr::sincos<T>(two_pi * u2, s, c);
    const Vec<T> ux = radius * c * sx, uy = radius * s * sy;
    const Vec<T> t_goal = box_entry<T>(px, py, ux, uy, sc.goal);
    Vec<T> t_obs = broadcast<T>(inf);
    for (std::int64_t k = 0; k < K; ++k) {
      const Vec<T> e = box_entry<T>(px, py, ux, uy, sc.boxes.data() + 4 * k);
      t_obs = e < t_obs ? e : t_obs;
    }
    const Vec<T> ex = exit_parameter<T>(px, ux, sc.lo, sc.hi), ey = exit_parameter<T>(py, uy, sc.lo, sc.hi);
    const Vec<T> t_exit = ex < ey ? ex : ey;
    I reach;
    if (sc.endpoint) {
      const Vec<T> gx = px + ux, gy = py + uy;
      const I inside = (gx >= sc.goal[0]) & (gx <= sc.goal[2]) & (gy >= sc.goal[1]) & (gy <= sc.goal[3]);
      reach = inside & (t_obs > T(1)) & (t_exit >= T(1));
    } else {
      reach = (t_goal <= T(1)) & (t_goal < t_obs) & (t_goal <= t_exit);
    }
    const I crash = ~reach & ((t_obs <= T(1)) | (t_exit < T(1)));
    px = px + ux;  // a moving lane moves by u; a lane absorbed here is reset below
    py = py + uy;
    t += 1;
    any = false;
    for (int l = 0; l < lanes<T>; ++l) {
      if (live[l] && (reach[l] || crash[l] || t[l] == steps)) {
        reached[ids[l] - begin] = reach[l] != 0;
        live[l] = next < end;
        ids[l] = std::uint32_t(live[l] ? next++ : begin);
        t[l] = 0, px[l] = start[0], py[l] = start[1];
      }
      any |= live[l];
      t[l] = live[l] ? t[l] : 0;  // a lane without a roll-out reads the first step's std
    }
  }
}

// Which of `chunk` roll-outs (ids 0 .. chunk - 1) reach the goal, on `threads` threads: a (chunk,)
// bool tensor.
at::Tensor box_prior_rollouts(at::Tensor stddev, at::Tensor start, at::Tensor obstacles, at::Tensor goal, double lo,
                              double hi, bool endpoint, int64_t key0, int64_t key1, int64_t first, int64_t chunk,
                              int64_t threads) {
  TORCH_CHECK(stddev.dim() == 2 && stddev.size(1) == 2 && stddev.size(0) > 0, "stddev: expected (T, 2), got ",
              stddev.sizes());
  TORCH_CHECK(stddev.device().is_cpu(), "stddev: the native kernel runs on the CPU");
  for (const auto& t : {start, obstacles, goal}) TORCH_CHECK(t.device().is_cpu(), "the native kernel runs on the CPU");
  TORCH_CHECK(start.numel() == 3, "start: expected (3,), got ", start.sizes());
  TORCH_CHECK(obstacles.dim() == 2 && obstacles.size(1) == 4, "obstacles: expected (K, 4), got ", obstacles.sizes());
  TORCH_CHECK(goal.numel() == 4, "goal: expected (4,), got ", goal.sizes());
  TORCH_CHECK(chunk > 0 && chunk <= (int64_t(1) << 24), "chunk: expected 1 ... 2**24 roll-outs, got ", chunk);
  TORCH_CHECK(first >= 0 && first + stddev.size(0) <= (int64_t(1) << 32), "first: the counters must stay below 2**32");
  auto reached = at::zeros({chunk}, stddev.options().dtype(at::kBool));
  AT_DISPATCH_FLOATING_TYPES(stddev.scalar_type(), "box_prior_rollouts", [&] {
    using T = scalar_t;
    const auto sd = stddev.contiguous(), st = start.to(stddev.dtype()).contiguous();
    const auto ob = obstacles.to(stddev.dtype()).contiguous(), gl = goal.to(stddev.dtype()).contiguous();
    Scene<T> sc;
    sc.boxes.assign(ob.data_ptr<T>(), ob.data_ptr<T>() + ob.numel());
    std::copy(gl.data_ptr<T>(), gl.data_ptr<T>() + 4, sc.goal);
    sc.lo = T(lo), sc.hi = T(hi), sc.endpoint = endpoint;
    const T *sp = sd.data_ptr<T>(), *xp = st.data_ptr<T>();
    auto* out = reinterpret_cast<std::uint8_t*>(reached.data_ptr<bool>());
    if (xp[2] != T(0)) {  // an absorbed start: every roll-out stays there
      reached.fill_(xp[2] == T(1));
      return;
    }
    torchbr::parallel_pieces(chunk, 1 << 12, threads, [] { return 0; }, [&](int, int64_t begin, int64_t end) {
      rollout_range<T>(sc, xp, sp, std::uint32_t(sd.size(0)), std::uint32_t(key0), std::uint32_t(key1),
                       std::uint32_t(first), begin, end, out + begin);
    });
  });
  return reached;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("box_prior_rollouts", &box_prior_rollouts, "which prior roll-outs of a batch reach the goal (see the header)",
        py::call_guard<py::gil_scoped_release>());
}

// The SVGD direction of one problem's P particles, laid out [coordinate][particle] with rows
// padded to Pp (a whole number of SIMD vectors), so the loops over particles vectorise:
//   phi_i = (1/P) sum_j k_ij [grad_j + (2/h)(x_i - x_j)],  k_ij = exp(-|x_i - x_j|^2 / h),
// h the lower median of the P(P-1)/2 pair distances over log P (torch.median's rule), the paper
// code's rule (numpy median of all P^2 distances, squared, over log P), or a fixed number.
// Used by the quadrotor kernel (svgd_quadrotor.cpp) and by the Stein operator of the compiled
// engine (stein_op.cpp).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include "vector_math.h"

namespace torchbr {

// The k-th smallest (from 0) of n values >= 0 by a radix select on their bit patterns, which
// order non-negative floats like the values: a byte per pass from the highest bit on which the
// values differ, keeping only those whose bytes so far match the answer's. `bits` (n) holds the
// values' bit patterns and is overwritten.
template <typename T>
T smallest(typename Simd<T>::Bits* bits, int64_t n, int64_t k) {
  using B = typename Simd<T>::Bits;
  B lo = bits[0], hi = bits[0];
  for (int64_t i = 1; i < n; ++i) {
    lo = std::min(lo, bits[i]);
    hi = std::max(hi, bits[i]);
  }
  int top = 8 * sizeof(T) - 1;  // the highest bit where lo and hi differ
  while (top > 0 && !(((lo ^ hi) >> top) & 1)) --top;
  for (int shift = std::max(top - 7, 0); n > 1; shift -= 8) {
    int32_t count[256] = {0};
    for (int64_t i = 0; i < n; ++i) ++count[(bits[i] >> shift) & 255];
    B digit = 0;
    while (k >= count[digit]) k -= count[digit++];
    int64_t kept = 0;
    for (int64_t i = 0; i < n; ++i)
      if (((bits[i] >> shift) & 255) == digit) bits[kept++] = bits[i];
    n = kept;
    if (shift == 0) break;
    shift = std::max(shift, 8);  // the last pass takes bits 0-7
  }
  T out;
  std::memcpy(&out, bits, sizeof(T));
  return out;
}

#if defined(__GNUC__) && !defined(__clang__)
// Sorting a few keys at once: a bitonic network over SIMD vectors of L lanes (GCC's vector
// extensions and __builtin_shuffle), every layer's partners and directions known at compile
// time, so each layer is a shuffle, a min, a max and a blend per vector.
constexpr int64_t kSortKeys = 128;

template <typename K>
struct Keys {
  typedef K V __attribute__((vector_size(kVectorBytes)));
  static constexpr int L = kVectorBytes / sizeof(K), NV = kSortKeys / L;
};

// One layer of the network: element i is compared with i ^ j, ascending where (i & k) == 0.
template <typename K, int k, int j>
inline void bitonic_layer(typename Keys<K>::V* v) {
  using V = typename Keys<K>::V;
  constexpr int L = Keys<K>::L, NV = Keys<K>::NV;
  if constexpr (j >= L) {  // partners in another vector
    _Pragma("GCC unroll 64") for (int q = 0; q < NV; ++q) {
      if (q & (j / L)) continue;
      const V a = v[q], b = v[q + j / L];
      const V lo = a < b ? a : b, hi = a < b ? b : a;
      const bool ascending = ((q * L) & k) == 0;
      v[q] = ascending ? lo : hi;
      v[q + j / L] = ascending ? hi : lo;
    }
  } else {  // partners in the same vector
    V partner;
    _Pragma("GCC unroll 64") for (int lane = 0; lane < L; ++lane) partner[lane] = lane ^ j;
    _Pragma("GCC unroll 64") for (int q = 0; q < NV; ++q) {
      V keep_min;
      _Pragma("GCC unroll 64") for (int lane = 0; lane < L; ++lane) {
        const int i = q * L + lane;
        keep_min[lane] = (((i & j) == 0) == ((i & k) == 0)) ? K(-1) : K(0);
      }
      const V a = v[q], b = __builtin_shuffle(a, partner);
      const V lo = a < b ? a : b, hi = a < b ? b : a;
      v[q] = keep_min ? lo : hi;
    }
  }
}

template <typename K, int k, int j>
inline void bitonic_merge(typename Keys<K>::V* v) {
  bitonic_layer<K, k, j>(v);
  if constexpr (j > 1) bitonic_merge<K, k, j / 2>(v);
}

template <typename K, int k = 2>
inline void bitonic_sort(typename Keys<K>::V* v) {
  bitonic_merge<K, k, k / 2>(v);
  if constexpr (k < kSortKeys) bitonic_sort<K, 2 * k>(v);
}

// Sorts keys[0 .. kSortKeys) ascending.
template <typename K>
inline void sort_keys(K* keys) {
  typename Keys<K>::V v[Keys<K>::NV];
  std::memcpy(v, keys, sizeof(v));
  bitonic_sort<K>(v);
  std::memcpy(keys, v, sizeof(v));
}
#else
constexpr int64_t kSortKeys = 0;  // no vector shuffles: every selection takes the radix select

template <typename K>
inline void sort_keys(K*) {}
#endif

// Per-thread scratch of the Stein direction for P particles.
template <typename T>
struct SteinScratch {
  int64_t P, Pp;
  std::vector<T> d2, K, rowsum;
  std::vector<typename Simd<T>::Bits> pairs;  // bit patterns of the pair distances
  explicit SteinScratch(int64_t P_)
      : P(P_), Pp((P_ + Simd<T>::lanes - 1) / Simd<T>::lanes * Simd<T>::lanes), d2(P * Pp), K(P * Pp), rowsum(Pp),
        pairs(std::max<int64_t>(P * (P - 1) / 2, kSortKeys)) {}
};

// The bandwidth h from the squared distances w.d2 (P rows of Pp): `bandwidth` > 0 is used as it
// is; otherwise the median rule (`paper`: the paper code's).
template <typename T>
T stein_bandwidth(double bandwidth, bool paper, SteinScratch<T>& w) {
  const int64_t P = w.P, Pp = w.Pp;
  if (bandwidth > 0) return static_cast<T>(bandwidth);
  if (P < 2) return T(1);
  const T* d2 = w.d2.data();
  const int64_t n = P * (P - 1) / 2;
  auto gather = [&]() {  // the pair distances' bit patterns, i < j: row i from column i + 1 on
    auto* out = w.pairs.data();
    for (int64_t i = 0; i + 1 < P; out += P - 1 - i, ++i) std::memcpy(out, d2 + i * Pp + i + 1, (P - 1 - i) * sizeof(T));
  };
  // Up to kSortKeys pairs: sorted once by the network (padded with the largest key); more: a
  // radix select per rank asked for.
  const bool sorted = n <= kSortKeys;
  if (sorted) {
    gather();
    std::fill(w.pairs.begin() + n, w.pairs.begin() + kSortKeys, std::numeric_limits<typename Simd<T>::Bits>::max());
    sort_keys(w.pairs.data());
  }
  auto pair_rank = [&](int64_t k) {  // the k-th smallest pair distance (squared)
    if (!sorted) {
      gather();
      return smallest<T>(w.pairs.data(), n, k);
    }
    T out;
    std::memcpy(&out, &w.pairs[k], sizeof(T));
    return out;
  };
  T med;
  if (paper) {
    // numpy's median of all P^2 distances: P zeros, then every pair twice; the mean of the two
    // middle values (one for odd P), squared.
    auto rank = [&](int64_t k) { return k < P ? int64_t(-1) : (k - P) / 2; };  // -1: a zero
    auto dist = [&](int64_t r) { return r < 0 ? T(0) : std::sqrt(pair_rank(r)); };
    const int64_t lo = rank((P * P - 1) / 2), hi = rank(P * P / 2);
    const T a = dist(lo), b = hi == lo ? a : dist(hi);
    const T mid = (a + b) / T(2);
    med = mid * mid;
  } else {
    med = pair_rank((n - 1) / 2);  // torch.median: the lower of the two middle values
  }
  return std::max(static_cast<T>(med / static_cast<T>(std::log(static_cast<double>(P)))),
                  std::numeric_limits<T>::min());
}

// Rows i .. i + B - 1 of the squared pair distances into w.d2: |x_i - x_j|^2 summed over the
// coordinates c in order, vectorised over j; B rows at a time, so that B independent sums hide
// each other's latency.
template <typename T, int B>
inline void pair_rows(const T* x, int64_t D, int64_t ld, int64_t i, SteinScratch<T>& w) {
  for (int64_t j = 0; j < w.Pp; j += Simd<T>::lanes) {
    Vec<T> acc[B];
    for (int b = 0; b < B; ++b) acc[b] = broadcast<T>(0);
    for (int64_t c = 0; c < D; ++c) {
      const T* row = x + c * ld;
      const Vec<T> xj = load(row + j);
      for (int b = 0; b < B; ++b) {
        const Vec<T> diff = row[i + b] - xj;
        acc[b] += diff * diff;
      }
    }
    for (int b = 0; b < B; ++b) store(w.d2.data() + (i + b) * w.Pp + j, acc[b]);
  }
}

// Coordinates c .. c + C - 1 of the Stein direction, C per pass over the kernel matrix w.K:
// step_i = (1/P) [sum_j k_ij grad_j + (2/h)(x_i rowsum_i - sum_j k_ij x_j)].
template <typename T, int C>
inline void stein_coords(const T* x, const T* grad, T* step, int64_t c, int64_t ld, T two_over_h, T inv_p,
                         SteinScratch<T>& w) {
  const int64_t P = w.P, Pp = w.Pp;
  const T* K = w.K.data();
  for (int64_t i = 0; i < Pp; i += Simd<T>::lanes) {
    Vec<T> drive[C], pull[C];
    for (int a = 0; a < C; ++a) drive[a] = pull[a] = broadcast<T>(0);
    for (int64_t j = 0; j < P; ++j) {
      const Vec<T> kj = load(K + j * Pp + i);  // k_ji = k_ij
      for (int a = 0; a < C; ++a) {
        drive[a] += kj * grad[(c + a) * ld + j];
        pull[a] += kj * x[(c + a) * ld + j];
      }
    }
    const Vec<T> rs = load(w.rowsum.data() + i);
    for (int a = 0; a < C; ++a)
      store(step + (c + a) * ld + i, (drive[a] + two_over_h * (load(x + (c + a) * ld + i) * rs - pull[a])) * inv_p);
  }
}

// The Stein direction `step` of particles x and log-target gradients grad, each D rows (one
// per coordinate) of w.Pp particles, consecutive rows `ld` apart: ld = Pp for scratch, or the
// coordinate stride of particles stored coordinate-first. Padding lanes hold any finite values
// and their results are never read.
template <typename T>
void stein(const T* x, const T* grad, T* step, int64_t D, int64_t ld, double bandwidth, bool paper,
           SteinScratch<T>& w) {
  const int64_t P = w.P, Pp = w.Pp, l = Simd<T>::lanes;
  int64_t i = 0;
  for (; i + 4 <= P; i += 4) pair_rows<T, 4>(x, D, ld, i, w);
  for (; i < P; ++i) pair_rows<T, 1>(x, D, ld, i, w);
  const T h = stein_bandwidth<T>(bandwidth, paper, w);
  const T* d2 = w.d2.data();
  T* K = w.K.data();
  for (int64_t i = 0; i < P * Pp; i += l) store(K + i, exp_nonpositive<T>(-(load(d2 + i) / h)));
  T* rowsum = w.rowsum.data();
  for (int64_t i = 0; i < Pp; i += l) {
    Vec<T> acc = broadcast<T>(0);
    for (int64_t j = 0; j < P; ++j) acc += load(K + j * Pp + i);  // K is symmetric: sum of column i
    store(rowsum + i, acc);
  }
  const T two_over_h = T(2) / h, inv_p = T(1) / static_cast<T>(P);
  int64_t c = 0;
  for (; c + 1 < D; c += 2) stein_coords<T, 2>(x, grad, step, c, ld, two_over_h, inv_p, w);
  if (c < D) stein_coords<T, 1>(x, grad, step, c, ld, two_over_h, inv_p, w);  // an odd D's last coordinate
}

}  // namespace torchbr

// Short SIMD vectors (GCC/Clang vector extensions: 64 bytes where the compiler targets AVX-512,
// else 32 bytes, AVX2 where it targets that) and the sin, cos, exp and log the native kernels need
// on them. The C library's are scalar calls.
// Accurate to a few units in the last place of float or double on the ranges stated;
// tests/test_native_svgd.py checks them against torch.
#pragma once

#include <cstdint>
#include <cstring>

namespace torchbr {

#ifdef __AVX512F__
constexpr int kVectorBytes = 64;
#else
constexpr int kVectorBytes = 32;
#endif

template <typename T>
struct Simd;

template <>
struct Simd<float> {
  typedef float V __attribute__((vector_size(kVectorBytes)));
  typedef std::int32_t I __attribute__((vector_size(kVectorBytes)));
  typedef std::uint32_t W __attribute__((vector_size(kVectorBytes)));  // 32-bit words, one per lane
  using Bits = std::uint32_t;
  static constexpr int lanes = kVectorBytes / 4;
  static constexpr float round_magic = 12582912.0f;  // 1.5 * 2^23: (y + m) - m rounds y, |y| < 2^22
  // pi/2 in three parts with few bits each, so n * part is exact for |n| < 2^12 (Cody-Waite).
  static constexpr float pio2_1 = 1.5703125f, pio2_2 = 4.837512969970703125e-4f, pio2_3 = 7.54978995489188216e-8f;
  static constexpr float ln2_1 = 0.693145751953125f, ln2_2 = 1.42860682030941723212e-6f;
  static constexpr float exp_floor = -87.0f;  // exp(x) is returned as 0 below it (< 2^-125)
  static constexpr int sin_terms = 5, cos_terms = 6, exp_terms = 8, log_terms = 5;
  static constexpr int mantissa = 23, bias = 127;
};

template <>
struct Simd<double> {
  typedef double V __attribute__((vector_size(kVectorBytes)));
  typedef std::int64_t I __attribute__((vector_size(kVectorBytes)));
  typedef std::uint32_t W __attribute__((vector_size(kVectorBytes / 2)));
  using Bits = std::uint64_t;
  static constexpr int lanes = kVectorBytes / 8;
  static constexpr double round_magic = 6755399441055744.0;  // 1.5 * 2^52
  static constexpr double pio2_1 = 1.57079625129699707031, pio2_2 = 7.54978941586159635336e-8,
                          pio2_3 = 5.39030285815811905290e-15;
  static constexpr double ln2_1 = 6.93147180369123816490e-01, ln2_2 = 1.90821492927058770002e-10;
  static constexpr double exp_floor = -708.0;
  static constexpr int sin_terms = 8, cos_terms = 9, exp_terms = 13, log_terms = 11;
  static constexpr int mantissa = 52, bias = 1023;
};

template <typename T>
using Vec = typename Simd<T>::V;

template <typename T>
inline Vec<T> load(const T* p) {
  Vec<T> v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}

template <typename T>
inline void store(T* p, Vec<T> v) {
  std::memcpy(p, &v, sizeof(v));
}

template <typename T>
inline Vec<T> broadcast(T a) {
  return Vec<T>{} + a;
}

// sin and cos: theta = n pi/2 + r, |r| <= pi/4 (three-part reduction, |theta| < 1e3 in float,
// 1e6 in double), Taylor series of sin r and cos r past the precision (Horner from the top
// term), then n mod 4 picks and signs them.
template <typename T>
inline void sincos(Vec<T> theta, Vec<T>& s, Vec<T>& c) {
  using S = Simd<T>;
  using I = typename S::I;
  const Vec<T> shifted = theta * T(0.63661977236758134308) + S::round_magic;
  const Vec<T> n = shifted - S::round_magic;
  const Vec<T> r = ((theta - n * S::pio2_1) - n * S::pio2_2) - n * S::pio2_3;
  const Vec<T> r2 = r * r;
  Vec<T> ps = broadcast<T>(1), pc = broadcast<T>(1);
  for (int k = S::sin_terms; k >= 1; --k) ps = T(1) - ps * r2 * (T(1) / T((2 * k) * (2 * k + 1)));
  for (int k = S::cos_terms; k >= 1; --k) pc = T(1) - pc * r2 * (T(1) / T((2 * k - 1) * (2 * k)));
  ps = ps * r;
  const I q = reinterpret_cast<const I&>(shifted) & 3;  // n mod 4 (the magic keeps n's low bits)
  const Vec<T> s0 = (q & 1) != 0 ? pc : ps, c0 = (q & 1) != 0 ? ps : pc;
  s = (q & 2) != 0 ? -s0 : s0;
  c = ((q + 1) & 2) != 0 ? -c0 : c0;
}

// exp(x) for x <= 0: x = n ln 2 + r, |r| <= ln 2 / 2, a Taylor series of e^r, times 2^n built in
// the exponent bits; 0 below Simd<T>::exp_floor.
template <typename T>
inline Vec<T> exp_nonpositive(Vec<T> x) {
  using S = Simd<T>;
  using I = typename S::I;
  const Vec<T> y = x < S::exp_floor ? broadcast<T>(S::exp_floor) : x;
  const Vec<T> n = (y * T(1.44269504088896340736) + S::round_magic) - S::round_magic;
  const Vec<T> r = (y - n * S::ln2_1) - n * S::ln2_2;
  Vec<T> p = broadcast<T>(1);
  for (int k = S::exp_terms; k >= 1; --k) p = T(1) + p * r * (T(1) / T(k));
  // (n + bias) + 2^mantissa holds n + bias in its low mantissa bits; shifting moves it to the exponent.
  const Vec<T> biased = (n + T(S::bias)) + T(std::int64_t(1) << S::mantissa);
  const I bits = reinterpret_cast<const I&>(biased) << S::mantissa;
  const Vec<T> scale = reinterpret_cast<const Vec<T>&>(bits);
  return x < S::exp_floor ? broadcast<T>(0) : p * scale;
}

// log(x) for positive normal x: x = m 2^e with m in (sqrt(1/2), sqrt(2)], log m = 2 atanh s,
// s = (m - 1) / (m + 1), |s| <= 0.172, by its odd series past the precision; plus e ln 2. Zero,
// subnormals, negatives, inf and NaN give finite wrong values: callers pass normal x > 0 only.
template <typename T>
inline Vec<T> log_positive(Vec<T> x) {
  using S = Simd<T>;
  using I = typename S::I;
  constexpr std::int64_t one = std::int64_t(S::bias) << S::mantissa;  // the bits of 1.0
  constexpr std::int64_t fraction = (std::int64_t(1) << S::mantissa) - 1;
  const I bits = reinterpret_cast<const I&>(x);
  I e = (bits >> S::mantissa) - S::bias;
  const I m_bits = (bits & fraction) | one;
  Vec<T> m = reinterpret_cast<const Vec<T>&>(m_bits);  // in [1, 2)
  const auto high = m > T(1.41421356237309504880);
  m = high ? m * T(0.5) : m;
  e = high ? e + 1 : e;
  const Vec<T> s = (m - T(1)) / (m + T(1)), s2 = s * s;
  Vec<T> p = broadcast<T>(T(1) / T(2 * S::log_terms + 1));
  for (int k = S::log_terms - 1; k >= 0; --k) p = T(1) / T(2 * k + 1) + p * s2;
  const Vec<T> n = __builtin_convertvector(e, Vec<T>);
  return (n * S::ln2_1 + T(2) * s * p) + n * S::ln2_2;
}

}  // namespace torchbr

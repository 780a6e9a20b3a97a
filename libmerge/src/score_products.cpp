#include "score_products.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/dtype.h>

#include <immintrin.h>

#include <atomic>
#include <bit>
#include <cstring>

namespace pwmerge::detail {

bool cpu_has_avx512f() {
  static const bool has = __builtin_cpu_supports("avx512f");
  return has;
}

namespace {
std::atomic<bool>& own_f32_kernel() {
  static std::atomic<bool> use{cpu_has_avx512f()};
  return use;
}
}  // namespace

bool router_uses_own_f32_kernel() { return own_f32_kernel().load(std::memory_order_relaxed); }
void set_router_uses_own_f32_kernel_for_testing(bool use) { own_f32_kernel().store(use && cpu_has_avx512f()); }

bool cpu_has_avx512_bf16() {
  static const bool has = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bf16");
  return has;
}

std::vector<std::uint16_t> to_bf16_rows(const Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>& a) {
  const Eigen::Index padded = bf16_padded_width(a.cols());
  std::vector<std::uint16_t> out(static_cast<std::size_t>(a.rows() * padded), 0);
  for (Eigen::Index r = 0; r < a.rows(); ++r)
    for (Eigen::Index k = 0; k < a.cols(); ++k) out[static_cast<std::size_t>(r * padded + k)] = float_to_bf16(a(r, k));
  return out;
}

namespace {
constexpr Eigen::Index kTokenBlock = 32;  // two vectors of 16 fp32 lanes
constexpr int kRowBlock = 8;               // 8 rows x 2 vectors: 16 accumulators

// Each row's 32 sums (two accumulators) into y, the first `valid` of them (the rest are padding).
template <int ROWS>
__attribute__((target("avx512f"))) void store_rows(const __m512 (&acc)[ROWS][2], float* y, Eigen::Index y_stride, Eigen::Index p0,
                                                   Eigen::Index valid) {
  for (int r = 0; r < ROWS; ++r) {
    alignas(64) float lanes[kTokenBlock];
    _mm512_store_ps(lanes, acc[r][0]);
    _mm512_store_ps(lanes + 16, acc[r][1]);
    std::memcpy(y + r * y_stride + p0, lanes, static_cast<std::size_t>(valid) * sizeof(float));
  }
}
}  // namespace

Bf16Tokens to_bf16_tokens(const Eigen::MatrixXf& h) {
  Bf16Tokens out{h.cols(), (h.cols() + kTokenBlock - 1) / kTokenBlock * kTokenBlock, bf16_padded_width(h.rows()) / 2, {}};
  out.values.assign(static_cast<std::size_t>(out.pairs * out.padded_tokens * 2), 0);
  for (Eigen::Index p = 0; p < h.cols(); ++p)
    for (Eigen::Index k = 0; k < h.rows(); ++k)
      out.values[static_cast<std::size_t>(((k / 2) * out.padded_tokens + p) * 2 + k % 2)] = float_to_bf16(h(k, p));
  return out;
}

namespace {

// ROWS rows from `a_rows` (row stride `stride` elements) times tokens [p0, p0 + 32) of `h`;
// each lane sums its depth pairs in order.
template <int ROWS>
__attribute__((target("avx512f,avx512bf16"))) void block(const std::uint16_t* a_rows, Eigen::Index stride, const Bf16Tokens& h, Eigen::Index p0,
                                                          float* y, Eigen::Index y_stride) {
  __m512 acc[ROWS][2];
  for (int r = 0; r < ROWS; ++r) acc[r][0] = acc[r][1] = _mm512_setzero_ps();
  const std::uint16_t* tokens = h.values.data() + p0 * 2;
  const auto pair_stride = h.padded_tokens * 2;
  for (Eigen::Index i = 0; i < h.pairs; ++i) {
    const __m512bh t0 = (__m512bh)_mm512_loadu_si512(tokens + i * pair_stride);
    const __m512bh t1 = (__m512bh)_mm512_loadu_si512(tokens + i * pair_stride + 32);
    for (int r = 0; r < ROWS; ++r) {
      std::uint32_t pair;
      std::memcpy(&pair, a_rows + r * stride + 2 * i, sizeof pair);
      const __m512bh a = (__m512bh)_mm512_set1_epi32(static_cast<int>(pair));
      acc[r][0] = _mm512_dpbf16_ps(acc[r][0], a, t0);
      acc[r][1] = _mm512_dpbf16_ps(acc[r][1], a, t1);
    }
  }
  store_rows<ROWS>(acc, y, y_stride, p0, std::min<Eigen::Index>(kTokenBlock, h.tokens - p0));
}

}  // namespace

F32Tokens to_f32_tokens(const Eigen::MatrixXf& h) {
  F32Tokens out{h.cols(), (h.cols() + kTokenBlock - 1) / kTokenBlock * kTokenBlock, h.rows(), {}};
  out.values.assign(static_cast<std::size_t>(out.depth * out.padded_tokens), 0.0f);
  for (Eigen::Index p = 0; p < h.cols(); ++p)
    for (Eigen::Index k = 0; k < h.rows(); ++k) out.values[static_cast<std::size_t>(k * out.padded_tokens + p)] = h(k, p);
  return out;
}

namespace {

// Depth [k0, k1) of ROWS rows times tokens [p0, p0 + 32), carried on from the partial sums in y
// (first: from zero).
template <int ROWS>
__attribute__((target("avx512f"))) void f32_block(const float* a_rows, Eigen::Index stride, const F32Tokens& h, Eigen::Index p0,
                                                  Eigen::Index k0, Eigen::Index k1, bool first, float* y, Eigen::Index y_stride) {
  const Eigen::Index valid = std::min<Eigen::Index>(kTokenBlock, h.tokens - p0);
  __m512 acc[ROWS][2];
  for (int r = 0; r < ROWS; ++r) {
    if (first) {
      acc[r][0] = acc[r][1] = _mm512_setzero_ps();
    } else {
      alignas(64) float lanes[kTokenBlock] = {};
      std::memcpy(lanes, y + r * y_stride + p0, static_cast<std::size_t>(valid) * sizeof(float));
      acc[r][0] = _mm512_load_ps(lanes);
      acc[r][1] = _mm512_load_ps(lanes + 16);
    }
  }
  const float* tokens = h.values.data() + p0;
  for (Eigen::Index k = k0; k < k1; ++k) {
    const __m512 t0 = _mm512_loadu_ps(tokens + k * h.padded_tokens);
    const __m512 t1 = _mm512_loadu_ps(tokens + k * h.padded_tokens + 16);
    for (int r = 0; r < ROWS; ++r) {
      const __m512 a = _mm512_set1_ps(a_rows[r * stride + k]);
      acc[r][0] = _mm512_fmadd_ps(a, t0, acc[r][0]);
      acc[r][1] = _mm512_fmadd_ps(a, t1, acc[r][1]);
    }
  }
  store_rows<ROWS>(acc, y, y_stride, p0, valid);
}

}  // namespace

void f32_products(const float* a, Eigen::Index count, const F32Tokens& h, float* y) {
  PWM_ASSERT(cpu_has_avx512f());
  PWM_ASSERT(count >= 0);
  // Depth in slabs of 256, so that a band's slab of A (128 x 256 floats, 128 KB), the tokens'
  // slab (256 x 320 floats) and the band's partial sums stay in L2 together.
  constexpr Eigen::Index kDepthSlab = 256;
  for (Eigen::Index k0 = 0; k0 < h.depth; k0 += kDepthSlab) {
    const Eigen::Index k1 = std::min(h.depth, k0 + kDepthSlab);
    for (Eigen::Index p0 = 0; p0 < h.tokens; p0 += kTokenBlock) {
      Eigen::Index r = 0;
      for (; r + kRowBlock <= count; r += kRowBlock)
        f32_block<kRowBlock>(a + r * h.depth, h.depth, h, p0, k0, k1, k0 == 0, y + r * h.tokens, h.tokens);
      for (; r < count; ++r) f32_block<1>(a + r * h.depth, h.depth, h, p0, k0, k1, k0 == 0, y + r * h.tokens, h.tokens);
    }
  }
}

void bf16_products(const std::uint16_t* a, Eigen::Index count, const Bf16Tokens& h, float* y) {
  PWM_ASSERT(cpu_has_avx512_bf16());
  PWM_ASSERT(count >= 0);
  const Eigen::Index stride = h.pairs * 2;
  // Token blocks outside, rows inside: a band's rows (128 x 2048 bf16 = 512 KB) stay in L2
  // while every token block passes over them.
  for (Eigen::Index p0 = 0; p0 < h.tokens; p0 += kTokenBlock) {
    Eigen::Index r = 0;
    for (; r + kRowBlock <= count; r += kRowBlock) block<kRowBlock>(a + r * stride, stride, h, p0, y + r * h.tokens, h.tokens);
    for (; r < count; ++r) block<1>(a + r * stride, stride, h, p0, y + r * h.tokens, h.tokens);
  }
}

}  // namespace pwmerge::detail

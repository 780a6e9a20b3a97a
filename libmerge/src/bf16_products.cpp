#include "bf16_products.h"

#include <pwmerge/error.h>

#include <immintrin.h>

#include <bit>
#include <cstring>

namespace pwmerge::detail {

bool cpu_has_avx512_bf16() {
  static const bool has = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bf16");
  return has;
}

std::uint16_t to_bf16(float value) {
  const std::uint32_t bits = std::bit_cast<std::uint32_t>(value);
  if ((bits & 0x7fffffffu) > 0x7f800000u) return static_cast<std::uint16_t>((bits >> 16) | 0x40u);  // quiet NaN
  const std::uint32_t rounding = 0x7fffu + ((bits >> 16) & 1u);
  return static_cast<std::uint16_t>((bits + rounding) >> 16);
}

std::vector<std::uint16_t> to_bf16_rows(const Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>& a) {
  const Eigen::Index padded = bf16_padded_width(a.cols());
  std::vector<std::uint16_t> out(static_cast<std::size_t>(a.rows() * padded), 0);
  for (Eigen::Index r = 0; r < a.rows(); ++r)
    for (Eigen::Index k = 0; k < a.cols(); ++k) out[static_cast<std::size_t>(r * padded + k)] = to_bf16(a(r, k));
  return out;
}

namespace {
constexpr Eigen::Index kTokenBlock = 32;  // two vectors of 16 fp32 lanes
constexpr int kRowBlock = 8;               // 8 rows x 2 vectors: 16 accumulators
}  // namespace

Bf16Tokens to_bf16_tokens(const Eigen::MatrixXf& h) {
  Bf16Tokens out{h.cols(), (h.cols() + kTokenBlock - 1) / kTokenBlock * kTokenBlock, bf16_padded_width(h.rows()) / 2, {}};
  out.values.assign(static_cast<std::size_t>(out.pairs * out.padded_tokens * 2), 0);
  for (Eigen::Index p = 0; p < h.cols(); ++p)
    for (Eigen::Index k = 0; k < h.rows(); ++k)
      out.values[static_cast<std::size_t>(((k / 2) * out.padded_tokens + p) * 2 + k % 2)] = to_bf16(h(k, p));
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
  const Eigen::Index valid = std::min<Eigen::Index>(kTokenBlock, h.tokens - p0);
  for (int r = 0; r < ROWS; ++r) {
    alignas(64) float lanes[kTokenBlock];
    _mm512_store_ps(lanes, acc[r][0]);
    _mm512_store_ps(lanes + 16, acc[r][1]);
    std::memcpy(y + r * y_stride + p0, lanes, static_cast<std::size_t>(valid) * sizeof(float));
  }
}

}  // namespace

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

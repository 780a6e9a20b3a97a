// Finiteness checks written so that the loops vectorise (std::isfinite in a loop does not):
// a value is NaN or infinite exactly when its exponent bits are all ones.
#pragma once

#include <bit>
#include <cstdint>
#include <span>

namespace pwmerge::detail {

inline bool all_finite(std::span<const double> values) {
  constexpr std::uint64_t kExponent = 0x7ff0000000000000ull;
  std::uint64_t bad = 0;
  for (const double v : values) bad |= (std::bit_cast<std::uint64_t>(v) & kExponent) == kExponent;
  return bad == 0;
}

inline bool all_finite(std::span<const float> values) {
  constexpr std::uint32_t kExponent = 0x7f800000u;
  std::uint32_t bad = 0;
  for (const float v : values) bad |= (std::bit_cast<std::uint32_t>(v) & kExponent) == kExponent;
  return bad == 0;
}

}  // namespace pwmerge::detail

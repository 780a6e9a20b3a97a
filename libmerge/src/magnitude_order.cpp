#include "magnitude_order.h"

#include <algorithm>
#include <array>
#include <bit>
#include <functional>

namespace pwmerge::detail {

namespace {

constexpr int kDigitBits = 12;
constexpr std::size_t kBins = std::size_t{1} << kDigitBits;
// Below this many candidates a direct selection is cheaper than another histogram.
constexpr std::size_t kDirectBelow = 2 * kBins;

// The digit of `bits` at `shift` (kDigitBits wide, fewer at the bottom).
inline std::size_t digit(std::uint64_t bits, int shift) { return static_cast<std::size_t>((bits >> shift) & (kBins - 1)); }

// In `hist`, the bin holding position k counted from the top bin down: returns the bin and
// leaves k as the position within it, adding the counts of the bins above to `larger`.
std::size_t bin_at(const std::array<std::uint32_t, kBins>& hist, Eigen::Index& k, Eigen::Index& larger) {
  for (std::size_t b = kBins; b-- > 0;) {
    const auto count = static_cast<Eigen::Index>(hist[b]);
    if (k < count) return b;
    k -= count;
    larger += count;
  }
  PWM_ASSERT(false);  // k was below the number of entries
  return 0;
}

}  // namespace

RankedMagnitude magnitude_at(std::span<const double> magnitudes, Eigen::Index k) {
  PWM_ASSERT(k >= 0 && static_cast<std::size_t>(k) < magnitudes.size());
  // A histogram counts in 32 bits: a larger input keeps to the direct selection.
  PWM_ASSERT(magnitudes.size() < (std::size_t{1} << 32));
  RankedMagnitude out;
  std::vector<std::uint64_t> candidates;
  int shift = 64 - kDigitBits;  // the top digit: sign (always 0) and the 11 exponent bits
  if (magnitudes.size() >= kDirectBelow) {
    std::array<std::uint32_t, kBins> hist{};
    for (const double m : magnitudes) ++hist[digit(std::bit_cast<std::uint64_t>(m), shift)];
    const std::size_t top = bin_at(hist, k, out.larger);
    candidates.reserve(hist[top]);
    for (const double m : magnitudes)
      if (const auto bits = std::bit_cast<std::uint64_t>(m); digit(bits, shift) == top) candidates.push_back(bits);
    // The candidates share every bit above `shift`; narrow them by the digits below.
    while (candidates.size() >= kDirectBelow && shift > 0) {
      shift = std::max(shift - kDigitBits, 0);
      hist.fill(0);
      for (const std::uint64_t bits : candidates) ++hist[digit(bits, shift)];
      const std::size_t bin = bin_at(hist, k, out.larger);
      std::erase_if(candidates, [&](std::uint64_t bits) { return digit(bits, shift) != bin; });
    }
  } else {
    candidates.reserve(magnitudes.size());
    for (const double m : magnitudes) candidates.push_back(std::bit_cast<std::uint64_t>(m));
  }
  const auto at = candidates.begin() + static_cast<std::ptrdiff_t>(k);
  std::nth_element(candidates.begin(), at, candidates.end(), std::greater<>());
  out.magnitude = std::bit_cast<double>(*at);
  out.larger += std::count_if(candidates.begin(), candidates.end(), [&](std::uint64_t bits) { return bits > *at; });
  return out;
}

MagnitudeBand::Boundary MagnitudeBand::boundary(const Eigen::MatrixXd& x, const std::vector<double>& magnitudes, Eigen::Index k) {
  Boundary b;
  if (k == 0 || k == x.size()) {
    b.kind = k == 0 ? Boundary::Kind::kNothing : Boundary::Kind::kEverything;
    return b;
  }
  const RankedMagnitude ranked = magnitude_at(magnitudes, k);
  b.magnitude = ranked.magnitude;
  // The entries larger come before position k; of those equal to it, the first k - larger in
  // flat (row-major) order do too, and the next one holds position k.
  const auto ties_before = static_cast<std::size_t>(k - ranked.larger);
  std::vector<Eigen::Index> ties;
  for (Eigen::Index j = 0; j < x.cols(); ++j)
    for (Eigen::Index i = 0; i < x.rows(); ++i)
      if (magnitudes[static_cast<std::size_t>(j * x.rows() + i)] == b.magnitude) ties.push_back(i * x.cols() + j);
  PWM_ASSERT(ties_before < ties.size());
  std::nth_element(ties.begin(), ties.begin() + static_cast<std::ptrdiff_t>(ties_before), ties.end());
  b.flat = ties[ties_before];
  return b;
}

}  // namespace pwmerge::detail

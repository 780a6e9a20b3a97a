#include "magnitude_order.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <functional>
#include <memory>
#include <optional>
#include <vector>

namespace pwmerge::detail {

namespace {

constexpr int kDigitBits = 12;
constexpr std::size_t kBins = std::size_t{1} << kDigitBits;
// Below this many entries sharing the fixed digits, ordering them directly is cheaper than
// another pass over the whole input.
constexpr Eigen::Index kDirectBelow = 2 * kBins;
constexpr std::uint64_t kMagnitudeMask = ~(std::uint64_t{1} << 63);
// The top digit of a non-finite double (exponent all ones).
constexpr std::size_t kNonFiniteTopDigit = 0x7FF;

inline std::uint64_t magnitude_bits(double v) { return std::bit_cast<std::uint64_t>(v) & kMagnitudeMask; }

// Four histograms filled in turn, entry i into histogram i % 4: consecutive entries often share
// a digit, and with one counter per digit each increment would wait for the previous one. Each
// has one spare bin past the digits for entries that do not share the fixed digits, so the pass
// has no branch.
class Histograms {
 public:
  void clear() {
    for (auto& h : counts_) h.fill(0);
  }
  void add(std::size_t i, std::size_t bin) { ++counts_[i & 3][bin]; }
  std::uint32_t total(std::size_t bin) const { return counts_[0][bin] + counts_[1][bin] + counts_[2][bin] + counts_[3][bin]; }
  static constexpr std::size_t kSpare = kBins;

 private:
  std::array<std::array<std::uint32_t, kBins + 1>, 4> counts_;
};

// The entries still in the running: those whose bits above `fixed_from` equal `prefix`.
struct Narrowed {
  std::uint64_t prefix = 0;
  int fixed_from = 64;    // 64: no digit fixed, every entry a candidate
  Eigen::Index k = 0;     // the position sought, counted among the candidates
  Eigen::Index larger = 0;  // entries above every candidate
  Eigen::Index count = 0;   // candidates
  bool candidate(std::uint64_t bits) const { return fixed_from == 64 || (bits >> fixed_from) == prefix; }
};

Narrowed narrow(std::span<const double> values, Eigen::Index k) {
  Narrowed s;
  s.k = k;
  s.count = static_cast<Eigen::Index>(values.size());
  if (s.count < kDirectBelow) return s;
  // A histogram counts in 32 bits.
  PWM_ASSERT(values.size() < (std::size_t{1} << 32));
  auto hist = std::make_unique<Histograms>();
  while (s.count >= kDirectBelow && s.fixed_from > 0) {
    const int shift = std::max(s.fixed_from - kDigitBits, 0);
    const std::uint64_t digit_mask = (std::uint64_t{1} << (s.fixed_from - shift)) - 1;
    hist->clear();
    if (s.fixed_from == 64) {
      for (std::size_t i = 0; i < values.size(); ++i) hist->add(i, (magnitude_bits(values[i]) >> shift) & digit_mask);
      PWM_ASSERT(hist->total(kNonFiniteTopDigit) == 0);  // magnitudes of finite entries only
    } else {
      for (std::size_t i = 0; i < values.size(); ++i) {
        const std::uint64_t bits = magnitude_bits(values[i]);
        hist->add(i, (bits >> s.fixed_from) == s.prefix ? (bits >> shift) & digit_mask : Histograms::kSpare);
      }
    }
    // The bin holding position k, counted from the top bin down.
    std::size_t bin = digit_mask + 1;
    for (;;) {
      PWM_ASSERT(bin > 0);  // k was below the number of candidates
      const auto in_bin = static_cast<Eigen::Index>(hist->total(--bin));
      if (s.k < in_bin) {
        s.count = in_bin;
        break;
      }
      s.k -= in_bin;
      s.larger += in_bin;
    }
    s.prefix = (s.fixed_from == 64 ? 0 : s.prefix << (s.fixed_from - shift)) | bin;
    s.fixed_from = shift;
  }
  return s;
}

// Position k: its magnitude, the entries larger, and the storage indices of the entries of
// exactly that magnitude (every one of them is a last candidate), in increasing order.
struct Position {
  RankedMagnitude ranked;
  std::vector<std::size_t> equal;
};

// Position k among `candidates` (magnitude bits, with their storage indices `where` in
// increasing order), `larger` entries lying above all of them.
Position position_among(const std::vector<std::uint64_t>& candidates, const std::vector<std::size_t>& where, Eigen::Index k,
                        Eigen::Index larger) {
  std::vector<std::uint64_t> ordered = candidates;
  const auto at = ordered.begin() + static_cast<std::ptrdiff_t>(k);
  std::nth_element(ordered.begin(), at, ordered.end(), std::greater<>());
  const std::uint64_t bits_at = *at;
  Position p;
  p.ranked.magnitude = std::bit_cast<double>(bits_at);
  p.ranked.larger = larger;
  for (std::size_t c = 0; c < candidates.size(); ++c) {
    p.ranked.larger += candidates[c] > bits_at;
    if (candidates[c] == bits_at) p.equal.push_back(where[c]);
  }
  return p;
}

// The radix selection: narrow by digits, then order the entries that share them.
Position position_by_digits(std::span<const double> values, Eigen::Index k) {
  const Narrowed s = narrow(values, k);
  std::vector<std::uint64_t> candidates;
  std::vector<std::size_t> where;
  candidates.reserve(static_cast<std::size_t>(s.count));
  where.reserve(static_cast<std::size_t>(s.count));
  for (std::size_t i = 0; i < values.size(); ++i)
    if (const std::uint64_t bits = magnitude_bits(values[i]); s.candidate(bits)) {
      PWM_ASSERT((bits >> 52) != kNonFiniteTopDigit);  // magnitudes of finite entries only
      candidates.push_back(bits);
      where.push_back(i);
    }
  PWM_ASSERT(static_cast<Eigen::Index>(candidates.size()) == s.count);
  return position_among(candidates, where, s.k, s.larger);
}

// Inputs from this size on first try a window guessed from a sample.
constexpr std::size_t kSampleFrom = 2 * kBins;

// The sampled route (Floyd and Rivest's idea): the magnitudes at two positions of an evenly
// spaced sample, a few standard deviations of a sample quantile either side of k's place in it,
// bracket position k with high probability; one pass then counts the entries above the bracket
// and collects those inside it, and position k is ordered out of those alone. When the bracket
// misses (a sample unlike the whole), nullopt: the caller takes the radix route. Either way the
// answer is exact; the sample only decides how fast it comes.
std::optional<Position> position_by_sample(std::span<const double> values, Eigen::Index k) {
  const std::size_t n = values.size();
  const std::size_t sample_size = std::clamp<std::size_t>(n / 32, 1024, std::size_t{1} << 16);
  // An odd stride: no even row count of a matrix stored by columns folds it onto a few rows.
  const std::size_t stride = (n / sample_size) | 1;
  std::vector<std::uint64_t> sample;
  sample.reserve(n / stride + 1);
  for (std::size_t i = 0; i < n; i += stride) sample.push_back(magnitude_bits(values[i]));
  const auto size = static_cast<double>(sample.size());
  // A sample quantile's position varies by at most sqrt(size) / 2 (its standard deviation at
  // the median); four of those either side.
  const auto margin = static_cast<std::ptrdiff_t>(2.0 * std::sqrt(size)) + 8;
  const auto centre = static_cast<std::ptrdiff_t>(static_cast<double>(k) / static_cast<double>(n) * size);
  const std::ptrdiff_t upper_at = centre - margin, lower_at = centre + margin;
  std::uint64_t upper = ~std::uint64_t{0}, lower = 0;  // the bracket [lower, upper] of magnitude bits
  auto descending = [&](std::ptrdiff_t at) {
    std::nth_element(sample.begin(), sample.begin() + at, sample.end(), std::greater<>());
    return sample[static_cast<std::size_t>(at)];
  };
  if (upper_at >= 0) upper = descending(upper_at);
  if (lower_at < static_cast<std::ptrdiff_t>(sample.size())) lower = descending(lower_at);
  Eigen::Index above = 0;
  std::vector<std::uint64_t> inside;
  std::vector<std::size_t> where;
  const auto expected = static_cast<std::size_t>(static_cast<double>(n) * 3.0 * static_cast<double>(2 * margin) / size) + 64;
  inside.reserve(expected);
  where.reserve(expected);
  std::uint64_t largest = 0;
  // In blocks, each entry written to the block's buffer and kept by advancing past it only when
  // it lies inside the bracket: no branch on the entries.
  constexpr std::size_t kBlock = 1024;
  std::array<std::uint64_t, kBlock> block_bits;
  std::array<std::size_t, kBlock> block_where;
  for (std::size_t from = 0; from < n; from += kBlock) {
    const std::size_t to = std::min(n, from + kBlock);
    std::size_t kept = 0;
    for (std::size_t i = from; i < to; ++i) {
      const std::uint64_t bits = magnitude_bits(values[i]);
      largest = std::max(largest, bits);
      above += bits > upper;
      block_bits[kept] = bits;
      block_where[kept] = i;
      kept += bits >= lower && bits <= upper;
    }
    inside.insert(inside.end(), block_bits.begin(), block_bits.begin() + static_cast<std::ptrdiff_t>(kept));
    where.insert(where.end(), block_where.begin(), block_where.begin() + static_cast<std::ptrdiff_t>(kept));
  }
  PWM_ASSERT((largest >> 52) != kNonFiniteTopDigit);  // magnitudes of finite entries only
  if (k < above || k >= above + static_cast<Eigen::Index>(inside.size())) return std::nullopt;
  // Every entry of position k's magnitude is inside the bracket, so its ties are all here.
  return position_among(inside, where, k - above, above);
}

Position position_at(std::span<const double> values, Eigen::Index k) {
  PWM_ASSERT(k >= 0 && static_cast<std::size_t>(k) < values.size());
  if (values.size() >= kSampleFrom)
    if (std::optional<Position> p = position_by_sample(values, k)) return std::move(*p);
  return position_by_digits(values, k);
}

}  // namespace

RankedMagnitude magnitude_at(std::span<const double> values, Eigen::Index k) { return position_at(values, k).ranked; }

MagnitudeBand::MagnitudeBand(const Eigen::MatrixXd& x, Eigen::Index first, Eigen::Index last) : cols_(x.cols()) {
  PWM_ASSERT(first >= 0 && first <= last && last <= x.size());
  end_ = boundary(x, last);
  begin_ = first == last ? end_ : boundary(x, first);
}

MagnitudeBand::Boundary MagnitudeBand::boundary(const Eigen::MatrixXd& x, Eigen::Index k) {
  Boundary b;  // position 0: nothing precedes it
  if (k == 0) return b;
  if (k == x.size()) {
    b.magnitude = -1;  // everything precedes position numel
    return b;
  }
  Position p = position_at(std::span<const double>(x.data(), static_cast<std::size_t>(x.size())), k);
  b.magnitude = p.ranked.magnitude;
  // The entries larger come before position k; of those equal to it, the first k - larger in
  // flat (row-major) order do too, and the next one holds position k.
  std::vector<Eigen::Index> flat;
  flat.reserve(p.equal.size());
  for (const std::size_t s : p.equal) {
    const auto i = static_cast<Eigen::Index>(s) % x.rows(), j = static_cast<Eigen::Index>(s) / x.rows();
    flat.push_back(i * x.cols() + j);
  }
  const auto ties_before = static_cast<std::size_t>(k - p.ranked.larger);
  PWM_ASSERT(ties_before < flat.size());
  std::nth_element(flat.begin(), flat.begin() + static_cast<std::ptrdiff_t>(ties_before), flat.end());
  b.flat = flat[ties_before];
  return b;
}

namespace {

// Entries [from, to) of a column: kept where the begin boundary does not precede them and the
// end boundary does. Within such a range each boundary's test is a plain comparison: `>=` for
// rows whose flat index lies before the boundary's entry, `>` for the others.
template <bool kBeginInclusive, bool kEndInclusive>
inline void keep_between(const double* __restrict column, double* __restrict out, Eigen::Index from, Eigen::Index to, double begin,
                         double end) {
  for (Eigen::Index i = from; i < to; ++i) {
    const double v = column[i], m = std::abs(v);
    const bool after_begin = kBeginInclusive ? !(m >= begin) : !(m > begin);
    const bool before_end = kEndInclusive ? m >= end : m > end;
    out[i] = after_begin && before_end ? v : 0.0;
  }
}

// Compiled for AVX-512, AVX2 and the baseline and picked at load time (target_clones):
// comparisons and selections only, so every version gives the same result.
__attribute__((target_clones("avx512f", "avx2", "default"))) void keep_column(const double* column, double* out, Eigen::Index rows,
                                                                              Eigen::Index begin_split, double begin,
                                                                              Eigen::Index end_split, double end) {
  // Rows [0, split) lie before a boundary's entry in flat order; three ranges cover both splits.
  const Eigen::Index low = std::min(begin_split, end_split), high = std::max(begin_split, end_split);
  keep_between<true, true>(column, out, 0, low, begin, end);
  if (begin_split < end_split)
    keep_between<false, true>(column, out, low, high, begin, end);
  else
    keep_between<true, false>(column, out, low, high, begin, end);
  keep_between<false, false>(column, out, high, rows, begin, end);
}

}  // namespace

Eigen::Index MagnitudeBand::Boundary::split(Eigen::Index j, Eigen::Index rows, Eigen::Index cols) const {
  // Row i of column j lies before the boundary's entry iff i * cols + j < flat.
  if (flat <= j) return 0;
  return std::min(rows, (flat - j + cols - 1) / cols);
}

void MagnitudeBand::select_column(const double* column, Eigen::Index rows, Eigen::Index j, double* out) const {
  PWM_ASSERT(j >= 0 && j < cols_);
  keep_column(column, out, rows, begin_.split(j, rows, cols_), begin_.magnitude, end_.split(j, rows, cols_), end_.magnitude);
}

Eigen::MatrixXd MagnitudeBand::select(const Eigen::MatrixXd& x) const {
  PWM_ASSERT(x.cols() == cols_);
  Eigen::MatrixXd kept(x.rows(), x.cols());  // every entry assigned below
  for (Eigen::Index j = 0; j < x.cols(); ++j) select_column(x, j, kept.col(j).data());
  return kept;
}

}  // namespace pwmerge::detail

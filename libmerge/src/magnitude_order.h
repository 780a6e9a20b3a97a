// The strict order every magnitude selection of pwmerge uses (TIES's trim, magnitude pruning,
// Breadcrumbs' band, weight-space TIES): magnitude descending, then row-major flat index
// ascending. Being total, it makes "the entries at positions [first, last)" one set everywhere.
//
// A band is found in linear time without ordering entries: the magnitude at a boundary position
// comes from a radix selection over the magnitudes' bit patterns (magnitude_at), and the entry
// that holds that position among equal magnitudes from one scan in flat order. The band is then
// a stateless test on (flat index, magnitude), so a caller can scan its matrix again, in any
// order, without keeping the selected entries (the two passes of a streamed consensus).
#pragma once

#include <pwmerge/error.h>

#include <Eigen/Dense>

#include <cmath>
#include <cstdint>
#include <span>
#include <vector>

namespace pwmerge::detail {

// Position k (0-based) of `magnitudes` in descending order: its value, and how many entries are
// strictly larger. Exact, and independent of the entries' order. The magnitudes are |x| of
// finite doubles: non-negative, so their IEEE bit patterns order as unsigned integers do. The
// selection runs on those patterns, 12 bits at a time from the top (sign and exponent first):
// a histogram pass finds the digit holding position k, the entries with that digit become the
// candidates, and the next digit narrows them, until few are left to select among directly.
// About two passes over the input in all, where nth_element over doubles took several with
// unpredictable branches (14% of a 36-expert TIES merge).
struct RankedMagnitude {
  double magnitude = 0;
  Eigen::Index larger = 0;
};
RankedMagnitude magnitude_at(std::span<const double> magnitudes, Eigen::Index k);

class MagnitudeBand {
 public:
  // Positions [first, last) of the order over the entries of `x`.
  MagnitudeBand(const Eigen::MatrixXd& x, Eigen::Index first, Eigen::Index last) : cols_(x.cols()) {
    PWM_ASSERT(first >= 0 && first <= last && last <= x.size());
    std::vector<double> magnitudes(static_cast<std::size_t>(x.size()));
    for (Eigen::Index i = 0; i < x.size(); ++i) magnitudes[static_cast<std::size_t>(i)] = std::abs(x.data()[i]);
    end_ = boundary(x, magnitudes, last);
    begin_ = first == last ? end_ : boundary(x, magnitudes, first);
  }

  // Whether entry (i, j), of magnitude `magnitude`, lies in the band.
  bool contains(Eigen::Index i, Eigen::Index j, double magnitude) const {
    const Eigen::Index flat = i * cols_ + j;
    return !begin_.precedes(flat, magnitude) && end_.precedes(flat, magnitude);
  }

  // The band's entries of `x` (the matrix it was found on) in place, the rest 0.
  Eigen::MatrixXd select(const Eigen::MatrixXd& x) const {
    PWM_ASSERT(x.cols() == cols_);
    Eigen::MatrixXd kept(x.rows(), x.cols());  // every entry assigned below
    for (Eigen::Index j = 0; j < x.cols(); ++j)
      for (Eigen::Index i = 0; i < x.rows(); ++i) kept(i, j) = contains(i, j, std::abs(x(i, j))) ? x(i, j) : 0.0;
    return kept;
  }

 private:
  // Position k of the order: the entries before it are those of larger magnitude and, of equal
  // magnitude, those of lower flat index than the entry at k.
  struct Boundary {
    enum class Kind { kNothing, kEverything, kAt } kind = Kind::kAt;
    double magnitude = 0;
    Eigen::Index flat = 0;
    bool precedes(Eigen::Index i, double m) const {
      if (kind != Kind::kAt) return kind == Kind::kEverything;
      return m > magnitude || (m == magnitude && i < flat);
    }
  };

  // `magnitudes` are |x| in x's (column-major) storage order.
  static Boundary boundary(const Eigen::MatrixXd& x, const std::vector<double>& magnitudes, Eigen::Index k);

  Eigen::Index cols_;
  Boundary begin_, end_;
};

}  // namespace pwmerge::detail

// The strict order every magnitude selection of pwmerge uses (TIES's trim, magnitude pruning,
// Breadcrumbs' band, weight-space TIES): magnitude descending, then row-major flat index
// ascending. Being total, it makes "the entries at positions [first, last)" one set everywhere.
//
// A band is found in linear time without ordering entries: the magnitude at a boundary position
// comes from a selection over a copy of the magnitudes (nth_element on plain doubles), and the
// entry that holds that position among equal magnitudes from one scan in flat order. The band is
// then a stateless test on (flat index, magnitude), so a caller can scan its matrix again, in any
// order, without keeping the selected entries (the two passes of a streamed consensus).
#pragma once

#include <pwmerge/error.h>

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <functional>
#include <vector>

namespace pwmerge::detail {

class MagnitudeBand {
 public:
  // Positions [first, last) of the order over the entries of `x`.
  MagnitudeBand(const Eigen::MatrixXd& x, Eigen::Index first, Eigen::Index last) : cols_(x.cols()) {
    PWM_ASSERT(first >= 0 && first <= last && last <= x.size());
    std::vector<double> magnitudes(static_cast<std::size_t>(x.size()));
    for (Eigen::Index i = 0; i < x.size(); ++i) magnitudes[static_cast<std::size_t>(i)] = std::abs(x.data()[i]);
    end_ = boundary(x, magnitudes, x.size(), last);
    // The `last` largest magnitudes are now magnitudes[0, last): position `first` lies among them.
    begin_ = first == last ? end_ : boundary(x, magnitudes, last, first);
  }

  // Whether entry (i, j), of magnitude `magnitude`, lies in the band.
  bool contains(Eigen::Index i, Eigen::Index j, double magnitude) const {
    const Eigen::Index flat = i * cols_ + j;
    return !begin_.precedes(flat, magnitude) && end_.precedes(flat, magnitude);
  }

  // The band's entries of `x` (the matrix it was found on) in place, the rest 0.
  Eigen::MatrixXd select(const Eigen::MatrixXd& x) const {
    PWM_ASSERT(x.cols() == cols_);
    Eigen::MatrixXd kept = Eigen::MatrixXd::Zero(x.rows(), x.cols());
    for (Eigen::Index j = 0; j < x.cols(); ++j)
      for (Eigen::Index i = 0; i < x.rows(); ++i)
        if (contains(i, j, std::abs(x(i, j)))) kept(i, j) = x(i, j);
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

  // `magnitudes[0, count)` holds the `count` largest magnitudes of `x` (all of them for the first
  // call); reorders that prefix. k < count unless k is 0 or the whole matrix.
  static Boundary boundary(const Eigen::MatrixXd& x, std::vector<double>& magnitudes, Eigen::Index count, Eigen::Index k) {
    Boundary b;
    if (k == 0 || k == x.size()) {
      b.kind = k == 0 ? Boundary::Kind::kNothing : Boundary::Kind::kEverything;
      return b;
    }
    PWM_ASSERT(k < count);
    const auto begin = magnitudes.begin();
    std::nth_element(begin, begin + k, begin + count, std::greater<>());
    b.magnitude = magnitudes[static_cast<std::size_t>(k)];
    // Everything larger sits before position k; the rest of the first k are ties, and the entry
    // at k is the next tie in flat order.
    const auto larger = std::count_if(begin, begin + k, [&](double m) { return m > b.magnitude; });
    const auto ties_before = static_cast<std::size_t>(k - static_cast<Eigen::Index>(larger));
    std::vector<Eigen::Index> ties;
    for (Eigen::Index j = 0; j < x.cols(); ++j)
      for (Eigen::Index i = 0; i < x.rows(); ++i)
        if (std::abs(x(i, j)) == b.magnitude) ties.push_back(i * x.cols() + j);
    PWM_ASSERT(ties_before < ties.size());
    std::nth_element(ties.begin(), ties.begin() + static_cast<std::ptrdiff_t>(ties_before), ties.end());
    b.flat = ties[ties_before];
    return b;
  }

  Eigen::Index cols_;
  Boundary begin_, end_;
};

}  // namespace pwmerge::detail

// The strict order every magnitude selection of pwmerge uses (TIES's trim, magnitude pruning,
// Breadcrumbs' band, weight-space TIES): magnitude descending, then row-major flat index
// ascending. Being total, it makes "the entries at positions [first, last)" one set everywhere.
//
// A band is found in linear time without ordering entries: the magnitude at a boundary position
// comes from a radix selection over the magnitudes' bit patterns (magnitude_at), and the entry
// that holds that position among equal magnitudes from the same selection's last candidates.
// The band is then a stateless test on (flat index, magnitude), so a caller can scan its matrix
// again, in any order and a column at a time, without keeping the selected entries (the one
// pass of a streamed consensus).
//
// Entries are finite doubles (asserted where they are read).
#pragma once

#include <pwmerge/error.h>

#include <Eigen/Dense>

#include <cstdint>
#include <limits>
#include <span>

namespace pwmerge::detail {

// Position k (0-based) of the magnitudes |v| of `values` in descending order: its value, and how
// many entries are strictly larger. Exact, and independent of the entries' order. Magnitudes of
// finite doubles order as their IEEE bit patterns (sign cleared) do as unsigned integers, and the
// selection runs on those patterns. From 8,192 entries on it first brackets position k by two
// positions of an evenly spaced sample and orders only the entries inside the bracket (one read
// pass); where the bracket misses, and for fewer entries, it selects by digits, 12 bits at a time
// from the top (the exponent first): each histogram pass, counting only the entries that share
// the digits fixed so far, fixes the next digit, until few entries share them.
struct RankedMagnitude {
  double magnitude = 0;
  Eigen::Index larger = 0;
};
RankedMagnitude magnitude_at(std::span<const double> values, Eigen::Index k);

class MagnitudeBand {
 public:
  // Positions [first, last) of the order over the entries of `x`.
  MagnitudeBand(const Eigen::MatrixXd& x, Eigen::Index first, Eigen::Index last);

  // Whether entry (i, j), of magnitude `magnitude`, lies in the band.
  bool contains(Eigen::Index i, Eigen::Index j, double magnitude) const {
    const Eigen::Index flat = i * cols_ + j;
    return !begin_.precedes(flat, magnitude) && end_.precedes(flat, magnitude);
  }

  // Column j of `x` (the matrix the band was found on) with the entries outside the band set to
  // 0, into out[0, x.rows()).
  void select_column(const Eigen::MatrixXd& x, Eigen::Index j, double* out) const { select_column(x.col(j).data(), x.rows(), j, out); }
  // The same from the column's values alone, column[0, rows) (column j of a matrix equal to it).
  void select_column(const double* column, Eigen::Index rows, Eigen::Index j, double* out) const;
  // The band's entries of `x` in place, the rest 0.
  Eigen::MatrixXd select(const Eigen::MatrixXd& x) const;

 private:
  // Position k of the order: the entries before it are those of larger magnitude and, of equal
  // magnitude, those of lower flat index than the entry at k. Position 0 is preceded by nothing
  // (a magnitude no finite entry exceeds or reaches with a negative index), position numel by
  // everything (a negative magnitude).
  struct Boundary {
    double magnitude = std::numeric_limits<double>::infinity();
    Eigen::Index flat = 0;
    bool precedes(Eigen::Index i, double m) const { return m > magnitude || (m == magnitude && i < flat); }
    // How many rows of column j (of a rows x cols matrix) lie before `flat` in row-major order.
    Eigen::Index split(Eigen::Index j, Eigen::Index rows, Eigen::Index cols) const;
  };
  static Boundary boundary(const Eigen::MatrixXd& x, Eigen::Index k);

  Eigen::Index cols_;
  Boundary begin_, end_;
};

}  // namespace pwmerge::detail

// SuiteSparse (CXSparse) behind one small class: an owned compressed-column double matrix
// with sorted row indices. Used where sparsity is real: TIES' trimmed weight-space updates,
// whose memory then scales with the kept entries instead of K dense copies.
#pragma once

#include <cstdint>
#include <memory>
#include <span>
#include <vector>

struct cs_dl_sparse;

namespace pwmerge::detail {

class SparseMatrix {
 public:
  struct Entry {
    std::int64_t row, col;
    double value;
  };
  // Entries must be distinct positions; any order.
  static SparseMatrix from_entries(std::int64_t rows, std::int64_t cols, const std::vector<Entry>& entries);
  // this + other (same shape), structural union; result rows sorted.
  SparseMatrix plus(const SparseMatrix& other) const;
  // Same pattern, every value replaced by its sign (-1, 0, +1).
  SparseMatrix signs() const;
  // An owned copy (the class is move-only so that copies are explicit).
  SparseMatrix plus_zero() const;

  std::int64_t rows() const;
  std::int64_t cols() const;
  std::int64_t nonzeros() const;
  std::span<const std::int64_t> column_starts() const;  // cols + 1
  std::span<const std::int64_t> row_indices() const;
  std::span<const double> values() const;

 private:
  struct Free {
    void operator()(cs_dl_sparse* m) const;
  };
  explicit SparseMatrix(cs_dl_sparse* m);
  static SparseMatrix sorted(cs_dl_sparse* unsorted);
  std::unique_ptr<cs_dl_sparse, Free> m_;
};

}  // namespace pwmerge::detail

#include "sparse_matrix.h"

#include <pwmerge/error.h>

#include <cs.h>

#include <algorithm>

namespace pwmerge::detail {

void SparseMatrix::Free::operator()(cs_dl_sparse* m) const { cs_dl_spfree(m); }

SparseMatrix::SparseMatrix(cs_dl_sparse* m) : m_(m) {
  if (!m) throw_error(ErrorCategory::kIo, "", "CXSparse could not allocate a sparse matrix (out of memory)");
}

SparseMatrix SparseMatrix::sorted(cs_dl_sparse* unsorted) {
  // Transposing twice sorts the row indices of every column (the CSparse idiom).
  SparseMatrix owner(unsorted);
  SparseMatrix t(cs_dl_transpose(owner.m_.get(), 1));
  return SparseMatrix(cs_dl_transpose(t.m_.get(), 1));
}

SparseMatrix SparseMatrix::from_entries(std::int64_t rows, std::int64_t cols, const std::vector<Entry>& entries) {
  SparseMatrix triplet(cs_dl_spalloc(rows, cols, std::max<std::int64_t>(1, static_cast<std::int64_t>(entries.size())), 1, 1));
  for (const auto& e : entries) PWM_ASSERT(cs_dl_entry(triplet.m_.get(), e.row, e.col, e.value) == 1);
  return sorted(cs_dl_compress(triplet.m_.get()));
}

SparseMatrix SparseMatrix::plus(const SparseMatrix& other) const {
  PWM_ASSERT(rows() == other.rows() && cols() == other.cols());
  return sorted(cs_dl_add(m_.get(), other.m_.get(), 1.0, 1.0));
}

SparseMatrix SparseMatrix::plus_zero() const { return sorted(cs_dl_add(m_.get(), m_.get(), 1.0, 0.0)); }

SparseMatrix SparseMatrix::signs() const {
  SparseMatrix copy = plus_zero();
  const std::int64_t nnz = copy.nonzeros();
  for (std::int64_t k = 0; k < nnz; ++k) {
    double& v = copy.m_->x[k];
    v = static_cast<double>((v > 0) - (v < 0));
  }
  return copy;
}

std::int64_t SparseMatrix::rows() const { return m_->m; }
std::int64_t SparseMatrix::cols() const { return m_->n; }
std::int64_t SparseMatrix::nonzeros() const { return m_->p[m_->n]; }
std::span<const std::int64_t> SparseMatrix::column_starts() const {
  return {reinterpret_cast<const std::int64_t*>(m_->p), static_cast<std::size_t>(m_->n + 1)};
}
std::span<const std::int64_t> SparseMatrix::row_indices() const {
  return {reinterpret_cast<const std::int64_t*>(m_->i), static_cast<std::size_t>(nonzeros())};
}
std::span<const double> SparseMatrix::values() const { return {m_->x, static_cast<std::size_t>(nonzeros())}; }

}  // namespace pwmerge::detail

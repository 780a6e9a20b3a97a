#include "gemm.h"

#include <cblas.h>

#include <mutex>

namespace pwmerge::detail {

void use_single_threaded_blas() {
  static std::once_flag once;
  std::call_once(once, [] { openblas_set_num_threads(1); });
}

void gemm_accumulate_f32(std::size_t m, std::size_t n, std::size_t k, const float* a, std::size_t lda, const float* b,
                         std::size_t ldb, float* c, std::size_t ldc) {
  use_single_threaded_blas();
  if (m == 0 || n == 0 || k == 0) return;
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, static_cast<blasint>(m), static_cast<blasint>(n), static_cast<blasint>(k),
              1.0f, a, static_cast<blasint>(lda), b, static_cast<blasint>(ldb), 1.0f, c, static_cast<blasint>(ldc));
}

}  // namespace pwmerge::detail

// The one dense kernel whose speed decides a compile: C += A B in float, row-major, through
// OpenBLAS. OpenBLAS is kept single-threaded (pwmerge parallelises across modules), so each
// product is computed by one thread in a fixed order and the result never depends on the
// number of workers.
#pragma once

#include <cstddef>

namespace pwmerge::detail {

// Makes OpenBLAS single-threaded (once per process). Called before any work that reaches
// BLAS, directly or through Eigen (EIGEN_USE_BLAS): pwmerge's own workers are the parallelism.
void use_single_threaded_blas();

// C (m x n, row stride ldc) += A (m x k, row stride lda) * B (k x n, row stride ldb).
void gemm_accumulate_f32(std::size_t m, std::size_t n, std::size_t k, const float* a, std::size_t lda, const float* b,
                         std::size_t ldb, float* c, std::size_t ldc);

}  // namespace pwmerge::detail

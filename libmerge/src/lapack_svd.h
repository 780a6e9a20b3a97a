// The one dense SVD every factorisation in pwmerge goes through: LAPACK's dgesdd (divide and
// conquer), from the LAPACK inside OpenBLAS, in double.
//
// Contract:
//  * x = u diag(s) v^T with u: m x q, s: q descending and >= 0, v: n x q, q = min(m, n).
//  * No sign convention: callers orient the vectors (apply_sign_convention).
//  * Deterministic: OpenBLAS runs single-threaded inside pwmerge (gemm.h), so the same input
//    gives the same bits whatever pwmerge's own thread count.
//  * A non-finite input, or LAPACK failing to converge, is a kNumeric Error naming `what`.
//
// Why not Eigen's BDCSVD, which pwmerge used until 2026-12: Eigen 3.4.0 (Debian 12's) reads the
// entry before an index array in BDCSVD::perturbCol0 when a matrix deflates to exactly repeated
// zero singular values. A weight-space TSV merge of four rank-8 experts is such a matrix; in a
// release build that read is undefined behaviour and gave NaN adapter factors. The same shape
// arises from identical experts on Core Space's Householder route. dgesdd has no such path; its
// speed is BDCSVD's to within about 20% either way (BM_ThinSvd in bench/micro_bench.cpp).
#pragma once

#include <pwmerge/nonlinear_operators.h>

#include <Eigen/Dense>

#include <string_view>

namespace pwmerge::detail {

ThinSvd lapack_thin_svd(const Eigen::MatrixXd& x, std::string_view what);

}  // namespace pwmerge::detail

#include "lapack_svd.h"

#include "finite.h"
#include "gemm.h"

#include <pwmerge/error.h>

#include <climits>
#include <cstddef>
#include <string>
#include <vector>

// LAPACK's Fortran interface as OpenBLAS exports it (Debian ships no lapack.h beside OpenBLAS's
// cblas.h). gfortran passes each CHARACTER argument's length after the others.
extern "C" void dgesdd_(const char* jobz, const int* m, const int* n, double* a, const int* lda, double* s, double* u, const int* ldu,
                        double* vt, const int* ldvt, double* work, const int* lwork, int* iwork, int* info, std::size_t jobz_length);

namespace pwmerge::detail {
namespace {

int lapack_dimension(Eigen::Index value, std::string_view what) {
  if (value > INT_MAX) throw_error(ErrorCategory::kUnsupported, "", std::string(what) + ": a dimension of " + std::to_string(value) + " is beyond LAPACK's 32-bit indices");
  return static_cast<int>(value);
}

}  // namespace

ThinSvd lapack_thin_svd(const Eigen::MatrixXd& x, std::string_view what) {
  const Eigen::Index q = std::min(x.rows(), x.cols());
  ThinSvd out{Eigen::MatrixXd(x.rows(), q), Eigen::VectorXd(q), Eigen::MatrixXd(x.cols(), q)};
  if (q == 0) return out;
  if (!all_finite(std::span<const double>(x.data(), static_cast<std::size_t>(x.size()))))
    throw_error(ErrorCategory::kNumeric, "", std::string(what) + ": the matrix to factorise is not finite");
  use_single_threaded_blas();
  const int m = lapack_dimension(x.rows(), what), n = lapack_dimension(x.cols(), what), k = static_cast<int>(q);
  Eigen::MatrixXd a = x;  // dgesdd overwrites its input
  Eigen::MatrixXd vt(q, x.cols());
  std::vector<int> iwork(8 * static_cast<std::size_t>(q));
  const char jobz = 'S';
  int info = 0, lwork = -1;
  double query = 0;
  dgesdd_(&jobz, &m, &n, a.data(), &m, out.s.data(), out.u.data(), &m, vt.data(), &k, &query, &lwork, iwork.data(), &info, 1);
  PWM_ASSERT(info == 0);
  if (!(query < static_cast<double>(INT_MAX)))
    throw_error(ErrorCategory::kUnsupported, "", std::string(what) + ": LAPACK's workspace for this SVD is beyond 32-bit indices");
  lwork = static_cast<int>(query);
  std::vector<double> work(static_cast<std::size_t>(lwork));
  dgesdd_(&jobz, &m, &n, a.data(), &m, out.s.data(), out.u.data(), &m, vt.data(), &k, work.data(), &lwork, iwork.data(), &info, 1);
  PWM_ASSERT(info >= 0);  // a negative info is an argument this code got wrong
  if (info > 0)
    throw_error(ErrorCategory::kNumeric, "", std::string(what) + ": LAPACK's SVD (dgesdd) did not converge (" + std::to_string(info) +
                                                 " superdiagonals left)");
  out.v = vt.transpose();
  return out;
}

}  // namespace pwmerge::detail

#include <pwmerge/knots_space.h>

#include <pwmerge/error.h>
#include <pwmerge/nonlinear_operators.h>

namespace pwmerge {

KnotsSpace build_knots_space(const CoreSpace& core) {
  PWM_ASSERT(!core.cores.empty());
  const Eigen::Index p = core.cores.front().rows(), q = core.cores.front().cols();
  Eigen::MatrixXd g(p, q * static_cast<Eigen::Index>(core.cores.size()));
  for (std::size_t t = 0; t < core.cores.size(); ++t) g.middleCols(static_cast<Eigen::Index>(t) * q, q) = core.cores[t];
  const ThinSvd svd = thin_svd(g);
  Eigen::Index k = 0;
  while (k < svd.s.size() && svd.s(k) > kKnotsCut) ++k;
  KnotsSpace space;
  const Eigen::MatrixXd u_c = svd.u.leftCols(k);
  space.u = core.u_b * u_c;
  space.s = svd.s.head(k);
  for (const auto& m : core.cores) space.objects.push_back((u_c.transpose() * m) * core.v_a.transpose());
  return space;
}

LowRankUpdate KnotsSpace::reconstruct_factors(const Eigen::MatrixXd& merged, Eigen::Index rank) const {
  const Eigen::Index k = u.cols();
  PWM_ASSERT(rank >= k && merged.rows() == k);
  LowRankUpdate out{Eigen::MatrixXd::Zero(u.rows(), rank), Eigen::MatrixXd::Zero(rank, merged.cols())};
  out.b.leftCols(k) = u;
  out.a.topRows(k) = merged;
  return out;
}

}  // namespace pwmerge

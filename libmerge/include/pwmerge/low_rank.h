// pwmerge/low_rank.h — the merged update of one module, as the compiler consumes it.
#pragma once

#include <pwmerge/formats/json.h>

#include <Eigen/Dense>

namespace pwmerge {

// dW = B A in the base tensor's layout.
struct LowRankUpdate {
  Eigen::MatrixXd b;  // m x k
  Eigen::MatrixXd a;  // k x n
  Eigen::Index rank() const { return b.cols(); }
};

// One module's merged update before lambda: low rank (Core Space merges, linear weight-space
// merges) or dense (nonlinear weight-space merges, which are full rank in general), plus the
// per-method diagnostics that users of the method look at.
struct ModuleUpdate {
  LowRankUpdate low_rank;
  Eigen::MatrixXd dense;  // used when non-empty
  Json diagnostics = Json::object();
  bool is_dense() const { return dense.size() > 0; }
};

struct TruncationReport {
  Eigen::Index kept = 0;
  double dropped_energy_fraction = 0.0;  // sum of dropped sigma^2 / sum of all sigma^2
};

// Best rank-`rank` approximation of B A in Frobenius norm (Eckart–Young), through QR of both
// factors and an SVD of the small k x k product; the singular values go into B. Keeps the
// update unchanged (up to rounding) when `rank` >= its rank. Sign convention as Core Space.
LowRankUpdate truncate_update(const LowRankUpdate& update, Eigen::Index rank, TruncationReport* report);
// The same for a dense update (thin SVD of the m x n matrix).
LowRankUpdate truncate_dense(const Eigen::MatrixXd& update, Eigen::Index rank, TruncationReport* report);

}  // namespace pwmerge

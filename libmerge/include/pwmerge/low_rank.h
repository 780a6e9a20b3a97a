// pwmerge/low_rank.h — a low-rank weight update dW = B A in the base tensor's layout.
#pragma once

#include <Eigen/Dense>

namespace pwmerge {

struct LowRankUpdate {
  Eigen::MatrixXd b;  // m x k
  Eigen::MatrixXd a;  // k x n
  Eigen::Index rank() const { return b.cols(); }
};

struct TruncationReport {
  Eigen::Index kept = 0;
  double dropped_energy_fraction = 0.0;  // sum of dropped sigma^2 / sum of all sigma^2
};

// Best rank-`rank` approximation of B A in Frobenius norm (Eckart–Young), through QR of both
// factors and an SVD of the small k x k product; the singular values go into B. Keeps the
// update unchanged (up to rounding) when `rank` >= its rank. Sign convention as Core Space.
LowRankUpdate truncate_update(const LowRankUpdate& update, Eigen::Index rank, TruncationReport* report);

}  // namespace pwmerge

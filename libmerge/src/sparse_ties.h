// Weight-space TIES on sparse trimmed updates: the same definition as ties_merge() on the
// dense dW_t = B_t A_t, but each expert's dense update lives only while it is trimmed, so the
// memory of a module is one dense m x n matrix plus the kept entries of all experts.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/nonlinear_operators.h>

#include <Eigen/Dense>

#include <vector>

namespace pwmerge {

Eigen::MatrixXd sparse_ties_merge(const std::vector<ExpertFactors>& experts, double density, SignMethod sign, TiesStats* stats);

}  // namespace pwmerge

// pwmerge/nuslerp.h — spherical interpolation of two experts' updates: `nuslerp`.
//
//   theta = acos(clamp(<M_0, M_1> / (||M_0|| ||M_1||), -1, 1))
//   NuSLERP(t) = sin((1 - t) theta) / sin(theta) M_0 + sin(t theta) / sin(theta) M_1
//              = (1 - t) M_0 + t M_1            where |sin theta| < 1e-8 (parallel or antiparallel)
// on the raw (unnormalised) updates of the two experts, M_0 the first in bank order, evaluated
// in double — mergekit's nuslerp with a base model and nuslerp_flatten (the whole module one
// vector), which needs no base weights. Only Frobenius quantities enter, so Core Space equals
// weight space exactly. t defaults to 0.5; mergekit derives it from two weights as w_1/(w_0+w_1),
// which --t replaces. Its row and column modes (not Core-Space expressible) are not offered;
// full-weight `slerp`, which needs the dense base, is slerp.h. Refused, naming the module: a bank of other
// than two experts, a module only one of them adapts, a zero update (no direction).
// Reference: arcee-ai/mergekit mergekit/merge_methods/nuslerp.py.
//
// Contract: deterministic; inputs one shape (asserted).
#pragma once

#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <string_view>

namespace pwmerge {

Eigen::MatrixXd nuslerp(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, std::string_view module, Json* diagnostics = nullptr);

// Shared with slerp: the Frobenius cosine of two matrices, clamped to [-1, 1], refusing a zero
// one (kUnsupported naming `module`; `what` says whose: "nuslerp: expert 0 of this module has a
// zero update"), and sin((1 - t) theta) / sin(theta) v0 + sin(t theta) / sin(theta) v1.
double nonzero_cosine(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, std::string_view module, std::string_view what);
Eigen::MatrixXd spherical_combination(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, double theta);

// The registry's operator (operators.h MatrixOperator).
Eigen::MatrixXd nuslerp_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge

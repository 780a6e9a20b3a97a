// pwmerge/slerp.h — spherical interpolation of two experts' full weights: `slerp`.
//
// mergekit's slerp (merge_methods/slerp.py) on W_0 + dW_0 and W_0 + dW_1, one vector per tensor:
//   d = <v_0, v_1> / (|v_0| |v_1|)
//   slerp(t) = (1 - t) v_0 + t v_1                                   if |d| > 0.9995
//            = sin((1 - t) theta) / sin(theta) v_0 + sin(t theta) / sin(theta) v_1,  theta = acos(d)
// on the raw (unnormalised) vectors, evaluated in double (mergekit: fp32 numpy). The update
// written is slerp(t) - W_0, so the compiler's lambda scales the departure from the base. The
// coefficients do not sum to 1, so W_0 itself is rescaled: the update is not low rank and needs
// the dense base, which is why slerp runs in weight space only (its default space) and needs
// the base checkpoint. A tensor neither expert adapts is W_0 in both and stays W_0; one that
// only one expert adapts interpolates W_0 + dW with W_0. t defaults to 0.5 (mergekit requires
// it). Refused, naming the module: a bank of other than two experts, a zero full weight (mergekit
// leaves vectors of norm <= 1e-8 unnormalised instead).
// Reference: arcee-ai/mergekit mergekit/merge_methods/slerp.py.
//
// Contract: deterministic; W_0 and the updates one shape (asserted).
#pragma once

#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <string_view>

namespace pwmerge {

// slerp(t) of the two full weights v0, v1.
Eigen::MatrixXd slerp(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, std::string_view module, Json* diagnostics = nullptr);

// The registry's operator (operators.h MatrixOperator): slerp(t) - W_0, with the base weight
// from the input and a zero update for an expert that does not adapt the module.
Eigen::MatrixXd slerp_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge

// pwmerge/model_stock.h — Model Stock on the experts' updates over their one base: `model-stock`.
//
//   c = mean over pairs i < j of cos(M_i, M_j) = <M_i, M_j> / (||M_i|| ||M_j||)   (Frobenius)
//   t = T c / (1 + (T - 1) c)
//   Model Stock = t * (1/T) sum_t M_t
// over the T experts adapting the module; no weights. Frobenius products and norms are the same
// for the cores and for the dense updates (dW_t = U_B M_t V_A^T with orthonormal bases), so Core
// Space equals weight space (to rounding). In Core Space the products come from the cores'
// factors M_t = P_t Q_t: <M_i, M_j> is the sum of the entries of (P_i^T P_j) o (Q_i Q_j^T), read
// off two R x R Grams of the stacked factors, and the mean sums the cores formed one at a time,
// so no core is held and the cost grows as R^3, not as the K^2 / 2 passes over K cores the
// entrywise products take (about K^4 r^2 entries read). Departure from mergekit (model_stock.py): mergekit divides
// by max(||M_i|| ||M_j||, 1e-6), which shrinks c toward 0 whenever the product of two norms is
// below 1e-6 — common for LoRA updates of a single module — so pwmerge uses the exact cosine.
// Refused, naming the module: fewer than two experts adapting it, an expert whose update is 0
// (no direction), and 1 + (T - 1) c = 0 (the unit updates sum to 0; t is undefined).
// Reference: Jang et al., "Model Stock" (ECCV 2024); arcee-ai/mergekit merge_methods/model_stock.py.
//
// Contract: deterministic; inputs one shape (asserted). model_stock_merge takes the products entry
// by entry; the operator from the factors when OperatorInput::factors is set (Core Space).
#pragma once

#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <string_view>

namespace pwmerge {

// `module` names the module in errors.
Eigen::MatrixXd model_stock_merge(const std::vector<Eigen::MatrixXd>& tensors, std::string_view module, Json* diagnostics = nullptr);

// The registry's operator (operators.h MatrixOperator).
Eigen::MatrixXd model_stock_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge

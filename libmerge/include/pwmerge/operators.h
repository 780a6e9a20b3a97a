// pwmerge/operators.h — merge operators and their options.
//
// Linear operators (this file): with expert weights w_t (default 1) and lambda,
//   WA:  dW = lambda * sum_t w_t dW_t / sum_t w_t     (the mean when weights are all 1)
//   TA:  dW = lambda * sum_t w_t dW_t                 (task arithmetic)
// An expert that does not adapt a module contributes a zero update there: WA still divides by
// the sum over all experts. In Core Space both are  M = sum_t c_t M_t  and exact.
//
// Contract
//  * MergeOptions::is_valid() reports "field = value, violated constraint" for the first
//    invalid field; the CLI turns it into a usage error.
//  * expert_coefficients() gives c_t per expert (lambda included), so every module and every
//    output format uses exactly the same numbers.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Dense>

namespace pwmerge {

enum class MergeMethod { kWA, kTA };

const char* method_name(MergeMethod method);
std::optional<MergeMethod> parse_method(const std::string& name);

struct MergeOptions {
  MergeMethod method = MergeMethod::kWA;
  // Global scale of the merged update.
  double lambda = 1.0;
  // One weight per expert in input order; empty means all 1.
  std::vector<double> weights;

  bool is_valid(std::size_t expert_count, std::string* error) const;
};

// c_t with lambda folded in; size == expert_count. Precondition: options valid.
std::vector<double> expert_coefficients(const MergeOptions& options, std::size_t expert_count);

// sum_t c_t M_t over the given cores, where coefficient_of[i] is the coefficient of cores[i].
Eigen::MatrixXd linear_merge(const std::vector<Eigen::MatrixXd>& cores, const std::vector<double>& coefficient_of);

}  // namespace pwmerge

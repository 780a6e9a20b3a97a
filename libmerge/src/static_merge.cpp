#include <pwmerge/static_merge.h>

#include <pwmerge/core_space.h>
#include <pwmerge/error.h>

namespace pwmerge {

UpdateProvider core_space_update(const ExpertBank& bank, const MergeOptions& options) {
  std::string error;
  if (!options.is_valid(bank.size(), &error)) throw_error(ErrorCategory::kUsage, "", error);
  const std::vector<double> coefficients = expert_coefficients(options, bank.size());
  return [&bank, coefficients](const BankModule& module) {
    std::vector<ExpertFactors> factors;
    std::vector<double> coefficient_of;
    for (const auto& entry : module.entries) {
      factors.push_back(bank.load(module, entry));
      coefficient_of.push_back(coefficients[entry.expert]);
    }
    const CoreSpace space = build_core_space(factors);
    return space.reconstruct_factors(linear_merge(space.cores, coefficient_of));
  };
}

Eigen::MatrixXd weight_space_update(const ExpertBank& bank, const BankModule& module, const MergeOptions& options) {
  const std::vector<double> coefficients = expert_coefficients(options, bank.size());
  Eigen::MatrixXd sum = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(module.rows), static_cast<Eigen::Index>(module.cols));
  for (const auto& entry : module.entries) {
    const ExpertFactors f = bank.load(module, entry);
    sum += coefficients[entry.expert] * (f.b * f.a);
  }
  return sum;
}

Json static_merge_record(const ExpertBank& bank, const MergeOptions& options) {
  Json experts = Json::array();
  for (const auto& e : bank.experts()) experts.push_back(e.name());
  Json record = {{"method", method_name(options.method)}, {"space", "core"}, {"lambda", options.lambda}, {"experts", experts}};
  record["weights"] = options.weights.empty() ? Json(nullptr) : Json(options.weights);
  return record;
}

}  // namespace pwmerge

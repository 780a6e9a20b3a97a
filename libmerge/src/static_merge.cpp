#include <pwmerge/static_merge.h>

#include <pwmerge/core_space.h>
#include <pwmerge/counter_rng.h>
#include <pwmerge/error.h>
#include <pwmerge/knots_space.h>
#include <pwmerge/methods.h>
#include <pwmerge/nonlinear_operators.h>

#include "fold.h"
#include "gemm.h"
#include "sparse_ties.h"

namespace pwmerge {
namespace {

// A nonlinear method's operator (its registry entry's) on the matrices of the experts that
// adapt a module; `weights` and `experts` are those experts' coefficients and bank indices.
Eigen::MatrixXd apply_method(const MergeOptions& resolved, const std::vector<Eigen::MatrixXd>& tensors, const std::vector<double>& weights,
                             const std::vector<std::size_t>& experts, std::string_view module, Json* diagnostics,
                             const Eigen::MatrixXd* base_weight = nullptr, const std::vector<LowRankUpdate>* factors = nullptr) {
  const MethodInfo& info = method_info(resolved.method);
  PWM_ASSERT(info.apply != nullptr);
  return info.apply(OperatorInput{tensors, weights, experts, module, *resolved.space, base_weight, factors}, resolved, diagnostics);
}

class StaticMerge final : public Merge {
 public:
  StaticMerge(const ExpertBank& bank, const MergeOptions& options, const Checkpoint* base)
      : bank_(bank), base_(base), options_(options.resolved()), coefficients_(expert_coefficients(options, bank.size())) {}

  ModuleUpdate update(const BankModule& module) const override;
  std::uint64_t rank(const BankModule& module) const override {
    if (is_linear(options_.method)) return weighted_factor_rank(module, coefficients_);
    // KnOTS objects are n wide: U Y has inner dimension k <= min(m, R), padded to that.
    if (options_.space == MergeSpace::kKnots) return std::min<std::uint64_t>(module.total_rank(), module.rows);
    return core_space_rank(module);
  }
  Json record() const override { return static_merge_record(bank_, options_); }
  std::optional<std::vector<double>> concatenation_coefficients() const override {
    if (!is_linear(options_.method)) return std::nullopt;
    return coefficients_;
  }
  bool dense_updates() const override { return options_.space == MergeSpace::kWeight && !is_linear(options_.method); }
  std::uint64_t working_set_bytes(const BankModule& module) const override {
    // Linear: the concatenated factors, scaled. Weight-space TIES: the kept entries of every
    // expert as (index, value) pairs, the votes, one dense update being trimmed and the result.
    // Other dense merges: every expert's m x n update and the result.
    const std::uint64_t mn = module.rows * module.cols, k = module.entries.size();
    if (is_linear(options_.method)) return 2 * sizeof(double) * (module.rows + module.cols) * module.total_rank();
    if (dense_updates() && options_.method == MergeMethod::kTIES)
      return static_cast<std::uint64_t>(sizeof(double) * static_cast<double>(mn) * (4 + 2 * static_cast<double>(k) * *options_.density));
    if (dense_updates()) return sizeof(double) * (k + 2) * mn;
    return core_space_working_set(module, cores());
  }

 private:
  // How this merge's Core Space holds its cores (KnOTS builds its objects from formed cores).
  Cores cores() const {
    return options_.space == MergeSpace::kCore && method_info(options_.method).cores_from_factors ? Cores::kFactorsOnly : Cores::kFormed;
  }

  const ExpertBank& bank_;
  const Checkpoint* base_;      // for methods that need the base weights (slerp); else may be null
  const MergeOptions options_;  // resolved: every parameter of the method set
  const std::vector<double> coefficients_;
};

ModuleUpdate StaticMerge::update(const BankModule& module) const {
  ModuleUpdate out;
  if (is_linear(options_.method)) {
    // A linear merge in Core Space, U_B (sum_t c_t M_t) V_A^T, is exactly sum_t c_t B_t A_t:
    // the concatenated, scaled factors. Writing them directly skips two SVDs per module and
    // gives one rank-R product to fold — the same update, in either space.
    out.low_rank = weighted_factor_sum(bank_, module, coefficients_);
    return out;
  }
  std::vector<ExpertFactors> factors;
  std::vector<double> weights;        // of the experts that adapt the module, in entry order
  std::vector<std::size_t> experts;   // their bank indices
  for (const auto& entry : module.entries) {
    factors.push_back(bank_.load(module, entry));
    weights.push_back(coefficients_[entry.expert]);
    experts.push_back(entry.expert);
  }
  if (options_.space == MergeSpace::kCore) {
    const CoreSpace space = build_core_space(factors, cores());
    out.low_rank = space.reconstruct_factors(
        apply_method(options_, space.cores, weights, experts, module.module, &out.diagnostics, nullptr, &space.factors));
    return out;
  }
  if (options_.space == MergeSpace::kKnots) {
    const KnotsSpace knots = build_knots_space(build_core_space(factors));
    const auto planned = static_cast<Eigen::Index>(rank(module));
    if (knots.u.cols() == 0) {  // every update below the cut: nothing to merge
      out.low_rank = {Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(module.rows), planned),
                      Eigen::MatrixXd::Zero(planned, static_cast<Eigen::Index>(module.cols))};
      out.diagnostics = {{"knots_rank", 0}};
      return out;
    }
    out.low_rank = knots.reconstruct_factors(apply_method(options_, knots.objects, weights, experts, module.module, &out.diagnostics), planned);
    out.diagnostics["knots_rank"] = knots.u.cols();
    return out;
  }
  if (options_.method == MergeMethod::kTIES) {
    TiesStats stats;
    out.dense = sparse_ties_merge(factors, *options_.density, *options_.sign_method, &stats);
    out.diagnostics = stats.to_json();
    return out;
  }
  std::vector<Eigen::MatrixXd> dense;
  for (const auto& f : factors) dense.push_back(f.b * f.a);
  factors.clear();
  Eigen::MatrixXd w0;
  if (method_info(options_.method).needs_base) {
    const auto m = static_cast<Eigen::Index>(module.rows), n = static_cast<Eigen::Index>(module.cols);
    w0 = Eigen::Map<const detail::RowMajorF>(detail::read_weights(*base_, module).get(), m, n).cast<double>();
  }
  out.dense = apply_method(options_, dense, weights, experts, module.module, &out.diagnostics, w0.size() ? &w0 : nullptr);
  return out;
}

}  // namespace

Eigen::MatrixXd merge_matrices(const MergeOptions& options, const std::vector<Eigen::MatrixXd>& tensors, const std::vector<double>& weights,
                               std::string_view module, Json* diagnostics, const std::vector<LowRankUpdate>* factors) {
  PWM_ASSERT(weights.size() == tensors.size());
  std::string error;
  if (!options.is_valid(tensors.size(), &error)) throw_error(ErrorCategory::kUsage, "", error);
  std::vector<std::size_t> experts(tensors.size());
  for (std::size_t i = 0; i < experts.size(); ++i) experts[i] = i;
  PWM_ASSERT(!factors || factors->size() == tensors.size());
  return apply_method(options.resolved(), tensors, weights, experts, module, diagnostics, nullptr, factors);
}

std::unique_ptr<Merge> make_static_merge(const ExpertBank& bank, const MergeOptions& options, const Checkpoint* base) {
  std::string error;
  if (!options.is_valid(bank.size(), &error)) throw_error(ErrorCategory::kUsage, "", error);
  if (options.method == MergeMethod::kSSR)
    throw_error(ErrorCategory::kUsage, "", "method ssr needs calibration statistics (--calib FILE): use make_ssr_merge()");
  if (method_info(options.method).needs_base && !base)
    throw_error(ErrorCategory::kUsage, "", std::string("method ") + method_name(options.method) +
                                                " interpolates the full weights, W0 + dW: it needs the base checkpoint (--base)");
  detail::use_single_threaded_blas();
  return std::make_unique<StaticMerge>(bank, options, base);
}

std::uint64_t core_space_rank(const BankModule& module) {
  return std::min<std::uint64_t>({module.total_rank(), module.rows, module.cols});
}

std::uint64_t core_space_working_set(const BankModule& module, Cores cores) {
  const std::uint64_t m = module.rows, n = module.cols, r = module.total_rank();
  const std::uint64_t p = std::min(m, r), q = std::min(n, r), k = module.entries.size();
  const std::uint64_t held = cores == Cores::kFormed ? k : 1;  // one core formed at a time
  const std::uint64_t doubles = (held + 6) * p * q  // the cores, the operator's work matrices
                                + 2 * (m + n) * r   // the experts' factors and their stacks
                                + m * p + n * q     // the bases U_B, V_A
                                + r * (p + q)       // the cores' factors
                                + (m + n) * q;      // the merged factors
  return sizeof(double) * doubles;
}

std::uint64_t weighted_factor_rank(const BankModule& module, const std::vector<double>& coefficients) {
  std::uint64_t rank = 0;
  for (const auto& entry : module.entries)
    if (coefficients[entry.expert] != 0.0) rank += entry.lora->rank();
  return rank;
}

LowRankUpdate weighted_factor_sum(const ExpertBank& bank, const BankModule& module, const std::vector<double>& coefficients) {
  PWM_ASSERT(coefficients.size() == bank.size());
  std::vector<std::pair<double, ExpertFactors>> kept;
  Eigen::Index total = 0;
  for (const auto& entry : module.entries) {
    if (coefficients[entry.expert] == 0.0) continue;
    kept.emplace_back(coefficients[entry.expert], bank.load(module, entry));
    total += kept.back().second.b.cols();
  }
  LowRankUpdate out;
  out.b.resize(static_cast<Eigen::Index>(module.rows), total);
  out.a.resize(total, static_cast<Eigen::Index>(module.cols));
  Eigen::Index at = 0;
  for (const auto& [c, f] : kept) {
    out.b.middleCols(at, f.b.cols()) = c * f.b;
    out.a.middleRows(at, f.a.rows()) = f.a;
    at += f.b.cols();
  }
  return out;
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
  const MergeOptions o = options.resolved();
  Json record = {{"method", method_name(o.method)}, {"space", space_name(*o.space)}, {"experts", experts}};
  record["weights"] = o.weights.empty() ? Json(nullptr) : Json(o.weights);
  // Then the method's own parameters, as its registry entry lists them (lambda is recorded
  // per output, space and weights above), each as used: given or the method's default.
  for (const auto& name : method_info(o.method).parameters) {
    if (const auto field = numeric_option(name)) record[name] = *(o.*field);
    else if (const auto choice = choice_text(o, name)) record[name] = *choice;
    else if (name == "seed") {
      record[name] = *o.seed;
      record["rng"] = kCounterRngName;
    } else PWM_ASSERT(name == "lambda" || name == "space" || name == "weights");
  }
  return record;
}

MergeOptions merge_options_from_record(const InputJson& record, const std::string& source) {
  auto field = [&](const char* name) -> const InputJson& {
    const auto it = record.find(name);
    if (it == record.end()) throw_error(ErrorCategory::kFormat, source, std::string("merge record has no '") + name + "'");
    return *it;
  };
  auto text = [&](const char* name) { return json_string(field(name), source, std::string("merge.") + name); };
  MergeOptions o;
  const std::string method = text("method");
  const auto parsed = parse_method(method);
  if (!parsed) throw_error(ErrorCategory::kFormat, source, "merge.method '" + method + "' is not a static method pwmerge can re-run");
  o.method = *parsed;
  const std::string space = text("space");
  const auto parsed_space = parse_space(space);
  if (!parsed_space) throw_error(ErrorCategory::kFormat, source, "merge.space '" + space + "' is not core, weight or knots");
  o.space = *parsed_space;
  o.lambdas = {json_number(field("lambda"), source, "merge.lambda")};
  if (const InputJson& w = field("weights"); !w.is_null()) {
    if (!w.is_array()) throw_error(ErrorCategory::kFormat, source, "merge.weights must be null or a list of numbers");
    for (const auto& v : w) o.weights.push_back(json_number(v, source, "merge.weights[]"));
  }
  for (const auto& name : find_merge_method(method)->parameters) {
    const std::string where = "merge." + name;
    if (const auto member = numeric_option(name)) o.*member = json_number(field(name.c_str()), source, where);
    else if (name == "seed") {
      const InputJson& seed = field("seed");
      if (!seed.is_number_unsigned()) throw_error(ErrorCategory::kFormat, source, where + " must be a non-negative integer");
      o.seed = seed.get<std::uint64_t>();
      if (text("rng") != kCounterRngName)
        throw_error(ErrorCategory::kFormat, source, "merge.rng names a generator this pwmerge does not have (it has " + std::string(kCounterRngName) + ")");
    }
    else if (find_merge_parameter(name)->type == ParameterInfo::Type::kChoice && name != "space") {
      const std::string s = text(name.c_str());
      if (!set_choice(o, name, s)) throw_error(ErrorCategory::kFormat, source, where + " '" + s + "' is not one of its choices");
    }
  }
  return o;
}

}  // namespace pwmerge

// SSR-Merge: the statistics accumulator, the router solve and the update of one module.
#include <pwmerge/ssr.h>

#include <pwmerge/error.h>

#include "gemm.h"
#include "ssr_blocks.h"

#include <cmath>

namespace pwmerge {
namespace {
constexpr const char* kRouterIdentity = "identity: no calibration tokens";
}  // namespace

std::vector<Eigen::Index> detail::block_ranks(const BankModule& module) {
  std::vector<Eigen::Index> ranks;
  for (const auto& e : module.entries) ranks.push_back(static_cast<Eigen::Index>(e.lora->rank()));
  return ranks;
}

SsrAccumulator::SsrAccumulator(Eigen::MatrixXd a_c, std::vector<Eigen::Index> block_ranks)
    : a_c_(std::move(a_c)), ranks_(std::move(block_ranks)), block_tokens_(ranks_.size(), 0) {
  Eigen::Index at = 0;
  for (const auto r : ranks_) {
    offsets_.push_back(at);
    at += r;
  }
  PWM_ASSERT(at == a_c_.rows());
  stats_.g = Eigen::MatrixXd::Zero(at, at);
  stats_.q = Eigen::MatrixXd::Zero(at, at);
}

void SsrAccumulator::add(std::size_t block, const Eigen::Ref<const RowMatrixXd>& x) {
  PWM_ASSERT(block < ranks_.size() && x.cols() == a_c_.cols());
  if (x.rows() == 0) return;
  // One GEMM per chunk: row t of Z^T is z_t = A_c x_t. G and Q are then two small products.
  const Eigen::MatrixXd zt = x * a_c_.transpose();
  stats_.g.noalias() += zt.transpose() * zt;
  const Eigen::Index o = offsets_[block], r = ranks_[block];
  stats_.q.middleRows(o, r).noalias() += zt.middleCols(o, r).transpose() * zt;
  stats_.tokens += static_cast<std::uint64_t>(x.rows());
  block_tokens_[block] += static_cast<std::uint64_t>(x.rows());
}

Eigen::MatrixXd ssr_router(const SsrModuleStats& stats, double ridge, const std::string& module) {
  PWM_ASSERT(stats.tokens > 0 && stats.g.rows() == stats.q.rows());
  const double n = static_cast<double>(stats.tokens);
  Eigen::MatrixXd g_bar = stats.g / n;
  g_bar.diagonal().array() += ridge;
  const Eigen::LLT<Eigen::MatrixXd> llt(g_bar);
  if (llt.info() != Eigen::Success)
    throw_tensor_error(ErrorCategory::kNumeric, "", module,
                       "SSR: G/N + ridge*I is not positive definite (ridge = " + std::to_string(ridge) + ", N = " + std::to_string(stats.tokens) +
                           "); raise --ridge");
  // R = Q_bar G_bar^-1, i.e. G_bar R^T = Q_bar^T since G_bar is symmetric (the code's solve(G_bar, Q_bar^T)^T).
  Eigen::MatrixXd r = llt.solve((stats.q / n).transpose()).transpose();
  if (!r.allFinite())
    throw_tensor_error(ErrorCategory::kNumeric, "", module, "SSR: the router R has non-finite entries; raise --ridge");
  return r;
}

double ssr_relative_output_error(const SsrModuleStats& stats, const Eigen::MatrixXd& b_c, const Eigen::MatrixXd& m,
                                 const std::vector<Eigen::Index>& block_ranks, double* target_energy) {
  // With C = B_c^T B_c and S the block diagonal of Q (block k: H_k H_k^T):
  //   sum_k ||B_k H_k||^2 = tr(S C),   error = tr(S C) - 2 tr(M Q^T C) + tr(M G M^T C).
  const Eigen::MatrixXd c = b_c.transpose() * b_c;
  double target = 0;
  Eigen::Index at = 0;
  for (const auto r : block_ranks) {
    target += stats.q.block(at, at, r, r).cwiseProduct(c.block(at, at, r, r).transpose()).sum();
    at += r;
  }
  const double cross = (m * stats.q.transpose()).cwiseProduct(c.transpose()).sum();
  const double quad = (m * stats.g * m.transpose()).cwiseProduct(c.transpose()).sum();
  if (target_energy) *target_energy = target;
  const double error = std::max(0.0, target - 2 * cross + quad);  // rounding can make it slightly negative
  return target > 0 ? std::sqrt(error / target) : 0.0;
}

namespace {

class SsrMerge final : public Merge {
 public:
  SsrMerge(const ExpertBank& bank, const SsrStatistics& stats, const MergeOptions& options, Json calibration)
      : bank_(bank), stats_(stats), options_(options.resolved()), calibration_(std::move(calibration)) {}

  ModuleUpdate update(const BankModule& module) const override;
  std::uint64_t rank(const BankModule& module) const override { return module.total_rank(); }
  Json record() const override { return ssr_merge_record(bank_, options_, calibration_); }

 private:
  const ExpertBank& bank_;
  const SsrStatistics& stats_;
  const MergeOptions options_;
  const Json calibration_;
};

ModuleUpdate SsrMerge::update(const BankModule& module) const {
  ModuleUpdate out;
  // B_c and A_c, scale folded, in expert order: the task-arithmetic factors SSR reweights.
  LowRankUpdate stacked = weighted_factor_sum(bank_, module, std::vector<double>(bank_.size(), 1.0));
  const auto found = stats_.modules.find(module.module);
  if (module.entries.size() < 2 || found == stats_.modules.end()) {
    out.low_rank = std::move(stacked);
    out.diagnostics = {{"router", module.entries.size() < 2 ? "single expert: passed through" : kRouterIdentity},
                       {"tokens", 0}};
    return out;
  }
  const SsrModuleStats& s = found->second;
  const std::vector<Eigen::Index> ranks = detail::block_ranks(module);
  const Eigen::MatrixXd router = ssr_router(s, *options_.ridge, module.module);
  const Eigen::Index r = router.rows();
  const Eigen::MatrixXd identity = Eigen::MatrixXd::Identity(r, r);
  double target = 0;
  const Json errors = {{"ssr", ssr_relative_output_error(s, stacked.b, router, ranks, &target)},
                       {"ta", ssr_relative_output_error(s, stacked.b, identity, ranks)},
                       {"wa", ssr_relative_output_error(s, stacked.b, identity / static_cast<double>(bank_.size()), ranks)}};
  out.low_rank.b = stacked.b * router;
  out.low_rank.a = std::move(stacked.a);
  out.diagnostics = {{"router", "ssr"}, {"tokens", s.tokens}, {"relative_output_error", errors}, {"target_energy", target}};
  return out;
}

}  // namespace

Json ssr_merge_record(const ExpertBank& bank, const MergeOptions& options, const Json& calibration) {
  Json r = static_merge_record(bank, options.resolved());
  r["calibration"] = calibration;
  return r;
}

std::unique_ptr<Merge> make_ssr_merge(const ExpertBank& bank, const SsrStatistics& stats, const MergeOptions& options, Json calibration) {
  std::string error;
  if (!options.is_valid(bank.size(), &error)) throw_error(ErrorCategory::kUsage, "", error);
  PWM_ASSERT(options.method == MergeMethod::kSSR);
  detail::use_single_threaded_blas();
  return std::make_unique<SsrMerge>(bank, stats, options, std::move(calibration));
}

Json ssr_summary(const std::vector<ModuleReport>& modules) {
  Json fallback = Json::array();
  double target = 0;
  std::map<std::string, double> error_energy;
  for (const auto& m : modules) {
    const Json& d = m.diagnostics;
    if (d.value("router", "") == kRouterIdentity) fallback.push_back(m.module);
    if (!d.contains("relative_output_error")) continue;
    const double t = d["target_energy"].get<double>();
    target += t;
    for (const auto& [method, e] : d["relative_output_error"].items()) error_energy[method] += e.get<double>() * e.get<double>() * t;
  }
  Json errors = Json::object();
  for (const auto& [method, e] : error_energy) errors[method] = target > 0 ? std::sqrt(e / target) : 0.0;
  return {{"modules_without_tokens", fallback}, {"relative_output_error", errors}};
}

}  // namespace pwmerge

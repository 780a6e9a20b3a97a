#include <pwmerge/proxies.h>

#include <pwmerge/ssr.h>

#include <algorithm>
#include <cmath>

namespace pwmerge {
namespace {

// Accumulates the output sums of one expert's raw inputs for one module, chunk by chunk.
void add_output_sums(const CalibrationFile& raw, const RawCalibrationTensor& tensor, const ModuleUpdate& merged, const ExpertFactors& expert,
                     ModuleProxies& p) {
  const auto width = static_cast<Eigen::Index>(tensor.width());
  const std::uint64_t chunk_rows = std::max<std::uint64_t>(1, kSsrChunkBytes / (sizeof(double) * tensor.width()));
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> x;
  for (std::uint64_t first = 0; first < tensor.rows(); first += chunk_rows) {
    const std::uint64_t count = std::min(chunk_rows, tensor.rows() - first);
    x.resize(static_cast<Eigen::Index>(count), width);
    raw.read_rows(tensor, first, std::span<double>(x.data(), static_cast<std::size_t>(x.size())));
    const Eigen::MatrixXd merged_out = merged.is_dense() ? Eigen::MatrixXd(merged.dense * x.transpose())
                                                         : Eigen::MatrixXd(merged.low_rank.b * (merged.low_rank.a * x.transpose()));
    const Eigen::MatrixXd expert_out = expert.b * (expert.a * x.transpose());
    p.out_merged_sq[tensor.expert] += merged_out.squaredNorm();
    p.out_inner[tensor.expert] += merged_out.cwiseProduct(expert_out).sum();
    p.out_expert_sq[tensor.expert] += expert_out.squaredNorm();
  }
}

// Per-expert measures and the norm ratio from sums of inner products and squared norms.
Json measures(const std::vector<double>& inner, const std::vector<double>& expert_sq, double merged_sq, double lambda) {
  Json retention = Json::array(), cosine = Json::array();
  double mean_norm = 0;
  for (std::size_t t = 0; t < inner.size(); ++t) {
    const double et = expert_sq[t];
    retention.push_back(et > 0 ? Json(lambda * inner[t] / et) : Json(nullptr));
    cosine.push_back(et > 0 && merged_sq > 0 ? Json((lambda < 0 ? -1 : 1) * inner[t] / std::sqrt(et * merged_sq)) : Json(nullptr));
    mean_norm += std::sqrt(et) / static_cast<double>(inner.size());
  }
  const Json relative = mean_norm > 0 ? Json(std::abs(lambda) * std::sqrt(merged_sq) / mean_norm) : Json(nullptr);
  return {{"retention", retention}, {"cosine", cosine}, {"relative_norm", relative}};
}

// sqrt(err / ref) per expert, null where the expert has no inputs (or a zero output on them).
Json output_errors(const std::vector<double>& err, const std::vector<double>& ref) {
  Json out = Json::array();
  for (std::size_t t = 0; t < err.size(); ++t) out.push_back(ref[t] > 0 ? Json(std::sqrt(err[t] / ref[t])) : Json(nullptr));
  return out;
}

}  // namespace

ModuleProxies module_proxies(const ExpertBank& bank, const BankModule& module, const ModuleUpdate& merged, const CalibrationFile* raw) {
  ModuleProxies p;
  p.inner.assign(bank.size(), 0.0);
  p.expert_sq.assign(bank.size(), 0.0);
  const LowRankUpdate& low = merged.low_rank;
  if (merged.is_dense()) {
    p.merged_sq = merged.dense.squaredNorm();
  } else if (low.rank() > 0) {
    p.merged_sq = ((low.b.transpose() * low.b).cwiseProduct(low.a * low.a.transpose())).sum();
  }
  // Each adapting expert's factors, read once; an expert that does not adapt the module has
  // dW_t = 0 there (empty factors).
  std::vector<ExpertFactors> factors(bank.size());
  for (auto& f : factors) {
    f.b = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(module.rows), 0);
    f.a = Eigen::MatrixXd::Zero(0, static_cast<Eigen::Index>(module.cols));
  }
  for (const auto& entry : module.entries) {
    const ExpertFactors& f = factors[entry.expert] = bank.load(module, entry);
    p.expert_sq[entry.expert] = ((f.b.transpose() * f.b).cwiseProduct(f.a * f.a.transpose())).sum();
    if (merged.is_dense()) p.inner[entry.expert] = ((f.b.transpose() * merged.dense).cwiseProduct(f.a)).sum();
    else if (low.rank() > 0) p.inner[entry.expert] = ((low.b.transpose() * f.b).cwiseProduct(low.a * f.a.transpose())).sum();
  }
  if (!raw || module.fan_in_fan_out) return p;
  p.out_merged_sq.assign(bank.size(), 0.0);
  p.out_inner.assign(bank.size(), 0.0);
  p.out_expert_sq.assign(bank.size(), 0.0);
  for (const auto& tensor : raw->raw())
    if (tensor.module == module.module) add_output_sums(*raw, tensor, merged, factors[tensor.expert], p);
  return p;
}

void ProxyCollector::add(const BankModule& module, const ModuleUpdate& merged) {
  ModuleProxies p = module_proxies(bank_, module, merged, raw_);
  const std::lock_guard<std::mutex> lock(mutex_);
  modules_[module.module] = std::move(p);
}

Json ProxyCollector::to_json(double lambda) const {
  const std::lock_guard<std::mutex> lock(mutex_);
  std::vector<double> inner(bank_.size(), 0.0), expert_sq(bank_.size(), 0.0);
  std::vector<double> error_sq(bank_.size(), 0.0), reference_sq(bank_.size(), 0.0);
  double merged_sq = 0;
  Json modules = Json::array();
  for (const auto& [name, p] : modules_) {  // name order: the sums are the same on every run
    for (std::size_t t = 0; t < inner.size(); ++t) {
      inner[t] += p.inner[t];
      expert_sq[t] += p.expert_sq[t];
    }
    merged_sq += p.merged_sq;
    Json m = {{"module", name}};
    const Json values = measures(p.inner, p.expert_sq, p.merged_sq, lambda);
    for (const auto& [key, value] : values.items()) m[key] = value;
    if (raw_ && !p.out_expert_sq.empty()) {
      std::vector<double> err(bank_.size()), ref(bank_.size());
      for (std::size_t t = 0; t < err.size(); ++t) {
        err[t] = std::max(0.0, lambda * lambda * p.out_merged_sq[t] - 2 * lambda * p.out_inner[t] + p.out_expert_sq[t]);
        ref[t] = p.out_expert_sq[t];
        error_sq[t] += err[t];
        reference_sq[t] += ref[t];
      }
      m["output_error"] = output_errors(err, ref);
    }
    modules.push_back(std::move(m));
  }
  Json names = Json::array();
  for (const auto& e : bank_.experts()) names.push_back(e.name());
  Json out = {{"experts", names}};
  const Json values = measures(inner, expert_sq, merged_sq, lambda);
  for (const auto& [key, value] : values.items()) out[key] = value;
  if (raw_) out["output_error"] = output_errors(error_sq, reference_sq);
  out["modules"] = std::move(modules);
  return out;
}

}  // namespace pwmerge

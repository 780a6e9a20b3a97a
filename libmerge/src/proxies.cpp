#include <pwmerge/proxies.h>

#include <cmath>

namespace pwmerge {
namespace {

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

}  // namespace

ModuleProxies module_proxies(const ExpertBank& bank, const BankModule& module, const ModuleUpdate& merged) {
  ModuleProxies p;
  p.inner.assign(bank.size(), 0.0);
  p.expert_sq.assign(bank.size(), 0.0);
  const LowRankUpdate& low = merged.low_rank;
  if (merged.is_dense()) {
    p.merged_sq = merged.dense.squaredNorm();
  } else if (low.rank() > 0) {
    p.merged_sq = ((low.b.transpose() * low.b).cwiseProduct(low.a * low.a.transpose())).sum();
  }
  for (const auto& entry : module.entries) {
    const ExpertFactors f = bank.load(module, entry);
    p.expert_sq[entry.expert] = ((f.b.transpose() * f.b).cwiseProduct(f.a * f.a.transpose())).sum();
    if (merged.is_dense()) p.inner[entry.expert] = ((f.b.transpose() * merged.dense).cwiseProduct(f.a)).sum();
    else if (low.rank() > 0) p.inner[entry.expert] = ((low.b.transpose() * f.b).cwiseProduct(low.a * f.a.transpose())).sum();
  }
  return p;
}

void ProxyCollector::add(const BankModule& module, const ModuleUpdate& merged) {
  ModuleProxies p = module_proxies(bank_, module, merged);
  const std::lock_guard<std::mutex> lock(mutex_);
  modules_[module.module] = std::move(p);
}

Json ProxyCollector::to_json(double lambda) const {
  const std::lock_guard<std::mutex> lock(mutex_);
  std::vector<double> inner(bank_.size(), 0.0), expert_sq(bank_.size(), 0.0);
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
    modules.push_back(std::move(m));
  }
  Json names = Json::array();
  for (const auto& e : bank_.experts()) names.push_back(e.name());
  Json out = {{"experts", names}};
  const Json values = measures(inner, expert_sq, merged_sq, lambda);
  for (const auto& [key, value] : values.items()) out[key] = value;
  out["modules"] = std::move(modules);
  return out;
}

}  // namespace pwmerge

// pwmerge/proxies.h — model-free quality measures of a merged update against each expert's.
//
// For a module with merged update dW (before lambda) and expert updates dW_t (scale folded;
// zero where expert t does not adapt the module), with <X, Y> the Frobenius inner product:
//   retention_t     = <dW, dW_t> / ||dW_t||^2           1 when dW keeps all of dW_t's direction
//   cosine_t        = <dW, dW_t> / (||dW|| ||dW_t||)
//   relative_norm   = ||dW|| / mean_t ||dW_t||
// Aggregated over the model, each measure is taken on the concatenation of all modules (sums
// of the per-module inner products and squared norms), so large modules weigh as much as
// their entries. At scale lambda, retention and relative_norm scale by lambda; cosine does not.
// Everything is computed from the factors without forming a dense m x n matrix:
//   <B A, B_t A_t> = sum((B^T B_t) .* (A A_t^T)),  <D, B_t A_t> = sum((B_t^T D) .* A_t).
// A measure whose denominator is zero (an expert with a zero update, a zero merge) is null.
//
// Contract: ProxyCollector::add() may be called from several threads; to_json() is the same
// whatever the order of the calls (modules are reported in name order).
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/low_rank.h>

#include <map>
#include <mutex>
#include <string>
#include <vector>

namespace pwmerge {

struct ModuleProxies {
  std::vector<double> inner;      // <dW, dW_t> per expert (bank order)
  std::vector<double> expert_sq;  // ||dW_t||^2 per expert
  double merged_sq = 0;           // ||dW||^2
};

ModuleProxies module_proxies(const ExpertBank& bank, const BankModule& module, const ModuleUpdate& merged);

class ProxyCollector {
 public:
  explicit ProxyCollector(const ExpertBank& bank) : bank_(bank) {}
  void add(const BankModule& module, const ModuleUpdate& merged);
  // {"experts": [names], "retention": [per expert], "cosine": [...], "relative_norm": x,
  //  "modules": [{"module", "retention", "cosine", "relative_norm"}]} at scale `lambda`.
  Json to_json(double lambda) const;

 private:
  const ExpertBank& bank_;
  mutable std::mutex mutex_;
  std::map<std::string, ModuleProxies> modules_;
};

}  // namespace pwmerge

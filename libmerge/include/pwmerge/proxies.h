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
// With raw calibration inputs (formats/calibration.h: rows x of module m recorded while expert
// t ran), also each expert's relative output error on its own inputs,
//   output_error_t = ||(lambda dW - dW_t) X_t|| / ||dW_t X_t||       (over the model: sums of squares)
// from the streamed sums a = ||dW X_t||^2, b = <dW X_t, dW_t X_t>, c = ||dW_t X_t||^2 (so any
// lambda: lambda^2 a - 2 lambda b + c), never holding more than one chunk of inputs.
// fan_in_fan_out modules (which SSR also refuses) and modules without inputs are left out.
//
// Contract: ProxyCollector::add() may be called from several threads; to_json() is the same
// whatever the order of the calls (modules are reported in name order).
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/calibration.h>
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
  // On expert t's own calibration inputs X_t (empty without them): ||dW X_t||^2,
  // <dW X_t, dW_t X_t>, ||dW_t X_t||^2.
  std::vector<double> out_merged_sq, out_inner, out_expert_sq;
};

ModuleProxies module_proxies(const ExpertBank& bank, const BankModule& module, const ModuleUpdate& merged, const CalibrationFile* raw = nullptr);

class ProxyCollector {
 public:
  // `raw`: a raw calibration file of this bank (CalibrationKind::kRaw), or null.
  explicit ProxyCollector(const ExpertBank& bank, const CalibrationFile* raw = nullptr) : bank_(bank), raw_(raw) {}
  void add(const BankModule& module, const ModuleUpdate& merged);
  // {"experts": [names], "retention": [per expert], "cosine": [...], "relative_norm": x,
  //  "output_error": [per expert] (with raw inputs),
  //  "modules": [{"module", "retention", "cosine", "relative_norm", "output_error"}]} at scale `lambda`.
  Json to_json(double lambda) const;

 private:
  const ExpertBank& bank_;
  const CalibrationFile* raw_;
  mutable std::mutex mutex_;
  std::map<std::string, ModuleProxies> modules_;
};

}  // namespace pwmerge

#include "concatenated_adapter.h"

#include <pwmerge/error.h>
#include <pwmerge/static_merge.h>

#include <algorithm>

namespace pwmerge::detail {
namespace {

float* floats(Buffer& bytes) { return reinterpret_cast<float*>(bytes.data.get()); }

}  // namespace

std::vector<FactorBytes> concatenated_adapter_factors(const ExpertBank& bank, const BankModule& module,
                                                      const std::vector<double>& coefficients, std::span<const double> lambdas) {
  PWM_ASSERT(coefficients.size() == bank.size() && !lambdas.empty());
  // PEFT's shapes whatever the base layout: lora_A [rank, in], lora_B [out, rank]. A
  // fan_in_fan_out base weight is stored [in, out], so there in = rows.
  const std::size_t in = module.fan_in_fan_out ? module.rows : module.cols;
  const std::size_t out = module.fan_in_fan_out ? module.cols : module.rows;
  const std::size_t rank = weighted_factor_rank(module, coefficients);
  const bool scale_a = module.fan_in_fan_out;  // B_t = s_t lora_A^T there: the scale goes on lora_A

  std::vector<FactorBytes> result;
  for (std::size_t v = 0; v < lambdas.size(); ++v) result.emplace_back(Buffer(rank * in * sizeof(float)), Buffer(out * rank * sizeof(float)));
  std::vector<double> values;
  std::size_t at = 0;  // the expert's first row of lora_A, first column of lora_B
  for (const auto& entry : module.entries) {
    const double c = coefficients[entry.expert];
    if (c == 0.0) continue;
    const std::size_t r = entry.lora->rank();
    // The general route's operands: load() folds scale_t into B_t, weighted_factor_sum
    // multiplies by c_t, the compiler by lambda; each a separate product in double.
    const auto scaled = [&](double x, double lambda) { return static_cast<float>(lambda * (c * (entry.scale * x))); };

    values.resize(r * in);
    bank.read_stored(entry, ExpertBank::Factor::kLoraA, values);
    for (std::size_t v = 0; v < lambdas.size(); ++v) {
      float* dst = floats(result[v].first) + at * in;
      if (scale_a)
        for (std::size_t i = 0; i < values.size(); ++i) dst[i] = scaled(values[i], lambdas[v]);
      else
        for (std::size_t i = 0; i < values.size(); ++i) dst[i] = static_cast<float>(values[i]);
    }

    values.resize(out * r);
    bank.read_stored(entry, ExpertBank::Factor::kLoraB, values);
    for (std::size_t v = 0; v < lambdas.size(); ++v) {
      float* dst = floats(result[v].second) + at;
      for (std::size_t row = 0; row < out; ++row) {
        const double* src = values.data() + row * r;
        float* to = dst + row * rank;
        if (scale_a)
          for (std::size_t j = 0; j < r; ++j) to[j] = static_cast<float>(src[j]);
        else
          for (std::size_t j = 0; j < r; ++j) to[j] = scaled(src[j], lambdas[v]);
      }
    }
    at += r;
  }
  PWM_ASSERT(at == rank);
  return result;
}

}  // namespace pwmerge::detail

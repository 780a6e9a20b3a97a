#include "fold.h"

#include <pwmerge/error.h>

#include "finite.h"
#include "gemm.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

namespace pwmerge::detail {

std::unique_ptr<float[]> read_weights(const Checkpoint& base, const BankModule& module) {
  // Uninitialised storage: decoded into at once.
  const TensorLocation& where = base.at(module.base_tensor);
  const TensorInfo& t = *where.tensor;
  std::unique_ptr<float[]> w(new float[static_cast<std::size_t>(t.numel())]);
  const Buffer raw(static_cast<std::size_t>(t.byte_size()));
  base.shards()[where.shard].read_into(t, std::span<std::byte>(raw.data.get(), raw.size));
  decode_to_float(t.dtype, raw.span(), std::span<float>(w.get(), static_cast<std::size_t>(t.numel())));
  return w;
}

void require_finite(const ExpertBank& bank, const BankModule& module, std::span<const float> values, Dtype out_dtype) {
  constexpr float kF16Max = 65504.0f;
  const bool f16 = out_dtype == Dtype::kF16;
  if (detail::all_finite(values) && (!f16 || std::none_of(values.begin(), values.end(), [](float v) { return std::fabs(v) > kF16Max; })))
    return;
  std::size_t i = 0;
  while (i < values.size() && std::isfinite(values[i]) && !(f16 && std::fabs(values[i]) > kF16Max)) ++i;
  const ModuleEntry* largest = &module.entries.front();
  for (const auto& e : module.entries)
    if (std::fabs(e.scale) > std::fabs(largest->scale)) largest = &e;
  const std::size_t cols = std::max<std::size_t>(1, values.size() / std::max<std::uint64_t>(1, module.rows));
  const auto g = [](double x) {
    char text[32];
    std::snprintf(text, sizeof text, "%g", x);
    return std::string(text);
  };
  throw Error(ErrorCategory::kNumeric, "", module.base_tensor, Error::kNoOffset,
              "the merged tensor is " + std::string(std::isfinite(values[i]) ? "out of the F16 range" : "not finite") + " at element [" +
                  std::to_string(i / cols) + ", " + std::to_string(i % cols) + "] (" + g(values[i]) +
                  "); the experts' scales or weights are too large (the largest scale is expert '" + bank.experts()[largest->expert].name() +
                  "': " + g(largest->scale) + ")");
}

// The experts' factors were checked finite when loaded; W0 is the base's own value.
Buffer fold_into(std::span<float> w, const ExpertBank& bank, const BankModule& module, const ModuleUpdate& update, const RowMajorF& a, double lambda,
                 Dtype out_dtype) {
  const auto m = static_cast<Eigen::Index>(module.rows), n = static_cast<Eigen::Index>(module.cols);
  if (update.is_dense()) {
    PWM_ASSERT(update.dense.rows() == m && update.dense.cols() == n);
    Eigen::Map<RowMajorF>(w.data(), m, n) += (lambda * update.dense).cast<float>();
  } else {
    PWM_ASSERT(update.low_rank.b.rows() == m && a.cols() == n);
    const RowMajorF b = (lambda * update.low_rank.b).cast<float>();
    detail::gemm_accumulate_f32(static_cast<std::size_t>(m), static_cast<std::size_t>(n), static_cast<std::size_t>(b.cols()), b.data(),
                                static_cast<std::size_t>(b.cols()), a.data(), static_cast<std::size_t>(n), w.data(), static_cast<std::size_t>(n));
  }
  require_finite(bank, module, w, out_dtype);
  Buffer out(w.size() * (dtype_bits(out_dtype) / 8));
  encode_from_float(out_dtype, w, std::span<std::byte>(out.data.get(), out.size));
  return out;
}

}  // namespace pwmerge::detail

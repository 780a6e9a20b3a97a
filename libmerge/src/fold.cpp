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

namespace {

constexpr float kF16Max = 65504.0f;

bool representable(std::span<const float> values, Dtype out_dtype) {
  return all_finite(values) &&
         (out_dtype != Dtype::kF16 || std::none_of(values.begin(), values.end(), [](float v) { return std::fabs(v) > kF16Max; }));
}

}  // namespace

void require_finite(const ExpertBank& bank, const BankModule& module, std::span<const float> values, Dtype out_dtype) {
  if (representable(values, out_dtype)) return;
  const bool f16 = out_dtype == Dtype::kF16;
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

FoldTerm::FoldTerm(const BankModule& module, ModuleUpdate&& update)
    : rows_(static_cast<Eigen::Index>(module.rows)), cols_(static_cast<Eigen::Index>(module.cols)) {
  if (update.is_dense()) {
    PWM_ASSERT(update.dense.rows() == rows_ && update.dense.cols() == cols_);
    dense_ = std::move(update.dense);
    return;
  }
  PWM_ASSERT(update.low_rank.b.rows() == rows_ && update.low_rank.a.cols() == cols_);
  const RowMajorF b = update.low_rank.b.cast<float>();
  const RowMajorF a = update.low_rank.a.cast<float>();
  const auto m = static_cast<std::size_t>(rows_), n = static_cast<std::size_t>(cols_), k = static_cast<std::size_t>(b.cols());
  product_.reset(new float[m * n]);  // the GEMM adds into it: zeroed
  std::fill_n(product_.get(), m * n, 0.0f);
  gemm_accumulate_f32(m, n, k, b.data(), k, a.data(), n, product_.get(), n);
}

namespace {

// w0 + lambda p in double, rounded once to float (see FoldTerm::fold).
void add_scaled(const float* w0, const float* p, double lambda, float* out, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<float>(static_cast<double>(w0[i]) + lambda * static_cast<double>(p[i]));
}

}  // namespace

// The experts' factors were checked finite when loaded; W0 is the base's own value.
void FoldTerm::fold(std::span<const float> w0, std::span<std::byte> out, const ExpertBank& bank, const BankModule& module, double lambda,
                    Dtype out_dtype) const {
  const std::size_t numel = w0.size(), width = dtype_bits(out_dtype) / 8;
  PWM_ASSERT(numel == static_cast<std::size_t>(rows_ * cols_) && out.size() == numel * width);
  if (!product_) {
    std::unique_ptr<float[]> w(new float[numel]);
    Eigen::Map<RowMajorF>(w.get(), rows_, cols_) = Eigen::Map<const RowMajorF>(w0.data(), rows_, cols_) + (lambda * dense_).cast<float>();
    require_finite(bank, module, std::span<const float>(w.get(), numel), out_dtype);
    encode_from_float(out_dtype, std::span<const float>(w.get(), numel), out);
    return;
  }
  // Chunks small enough to stay in the first-level cache between the add, the check and the
  // encoding.
  constexpr std::size_t kChunk = 2048;
  float chunk[kChunk];
  for (std::size_t at = 0; at < numel; at += kChunk) {
    const std::size_t len = std::min(kChunk, numel - at);
    add_scaled(w0.data() + at, product_.get() + at, lambda, chunk, len);
    const std::span<const float> values(chunk, len);
    if (!representable(values, out_dtype)) {
      // The error names the element by its place in the whole tensor: check the whole tensor.
      std::unique_ptr<float[]> w(new float[numel]);
      add_scaled(w0.data(), product_.get(), lambda, w.get(), numel);
      require_finite(bank, module, std::span<const float>(w.get(), numel), out_dtype);
      PWM_ASSERT(false);  // require_finite threw: a chunk of the same values did not pass
    }
    encode_from_float(out_dtype, values, out.subspan(at * width, len * width));
  }
}

Buffer FoldTerm::fold(std::span<const float> w0, const ExpertBank& bank, const BankModule& module, double lambda, Dtype out_dtype) const {
  Buffer out(w0.size() * (dtype_bits(out_dtype) / 8));
  fold(w0, std::span<std::byte>(out.data.get(), out.size), bank, module, lambda, out_dtype);
  return out;
}

}  // namespace pwmerge::detail

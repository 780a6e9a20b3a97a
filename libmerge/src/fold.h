// The fold of a checkpoint compile: W0 of a module read and decoded to float, W0 + lambda dW
// computed in float (the low-rank product through gemm.h, or a dense update added), checked
// finite (and within F16's range when that is the output type) and encoded in the output dtype.
// Private to the compiler.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/low_rank.h>

#include <Eigen/Dense>

#include <cstddef>
#include <memory>
#include <span>

namespace pwmerge::detail {

using RowMajorF = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// A byte buffer that is not zero-filled on allocation: module-sized buffers are overwritten at
// once, and zeroing them was a seventh of a compile's time.
struct Buffer {
  std::unique_ptr<std::byte[]> data;
  std::size_t size = 0;
  explicit Buffer(std::size_t n) : data(new std::byte[n]), size(n) {}
  std::span<const std::byte> span() const { return {data.get(), size}; }
};

// W0 of one module decoded to float. Read, not mapped: one copy from the page cache instead
// of a page fault per 4 KiB.
std::unique_ptr<float[]> read_weights(const Checkpoint& base, const BankModule& module);

// A merged tensor with an infinite or NaN element (or one F16 cannot hold) is never written:
// throws kNumeric naming the module, the first such element and the expert with the largest
// scale, the usual cause (lora_alpha 1e300, --weights 1e308).
void require_finite(const ExpertBank& bank, const BankModule& module, std::span<const float> values, Dtype out_dtype);

// w += lambda dW in place (w is the module's m x n weight, row-major), then encoded in
// `out_dtype`. `a` is the low-rank A factor already in float (shared by every lambda).
Buffer fold_into(std::span<float> w, const ExpertBank& bank, const BankModule& module, const ModuleUpdate& update, const RowMajorF& a, double lambda,
                 Dtype out_dtype);

}  // namespace pwmerge::detail

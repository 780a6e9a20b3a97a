// The fold of a checkpoint compile: W0 of a module read and decoded to float, W0 + lambda dW
// computed (the low-rank product through gemm.h once per module, or a dense update added),
// checked finite (and within F16's range when that is the output type) and encoded in the
// output dtype, in one pass over cache-sized chunks. Private to the compiler.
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

// The update a module's weights receive, in the form every lambda of a sweep shares: the
// low-rank product P = fl(B A) in float, computed once (one GEMM per module, not one per
// lambda), or the dense double update of a weight-space merge (moved in).
class FoldTerm {
 public:
  FoldTerm(const BankModule& module, ModuleUpdate&& update);
  // W0 + lambda dW, checked finite (and within F16's range when that is the output type) and
  // encoded in `out_dtype` into `out` (numel elements of it); `w0` is the module's m x n weight,
  // row-major, left unchanged.
  //  * low rank: each element is fl32(w0 + lambda * P) evaluated in double. For lambda = 1 that
  //    is fl32(w0 + P) exactly (double has more than 2 x 24 + 2 bits, so rounding twice is
  //    rounding once), the value the fold gave when it accumulated into W0 inside the GEMM.
  //  * dense: fl32(w0 + fl32(lambda * dW)).
  void fold(std::span<const float> w0, std::span<std::byte> out, const ExpertBank& bank, const BankModule& module, double lambda,
            Dtype out_dtype) const;
  Buffer fold(std::span<const float> w0, const ExpertBank& bank, const BankModule& module, double lambda, Dtype out_dtype) const;

 private:
  Eigen::Index rows_, cols_;
  Eigen::MatrixXd dense_;             // a dense update; empty for a low-rank one
  std::unique_ptr<float[]> product_;  // P, row-major; null for a dense update
};

}  // namespace pwmerge::detail

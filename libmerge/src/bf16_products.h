// The router's optional lower-precision score: the products A h with A and the tokens rounded
// to bf16 (round to nearest even) and each product summed in fp32 by AVX512-BF16's dot-product
// instruction (vdpbf16ps), about twice the fp32 FMA rate on the CPUs that have it.
//
// Contract:
//  * cpu_has_avx512_bf16() says whether this CPU runs the kernel; the functions below must only
//    be called when it does (the router refuses the bf16 score elsewhere).
//  * Each entry of the result is the sum over the depth, two terms at a time in depth order, in
//    one fp32 lane: the same bits for any band of rows and any thread, on a given CPU.
//  * Rounding to bf16 is the only approximation: the products of two bf16 values are exact in
//    fp32 and the sums are fp32 (tests compare with a double sum of the rounded inputs).
#pragma once

#include <Eigen/Dense>

#include <cstdint>
#include <vector>

namespace pwmerge::detail {

bool cpu_has_avx512_bf16();

// Round to nearest even, NaN kept a NaN (inputs here are finite).
std::uint16_t to_bf16(float value);

// Even width the kernel works in: depths go in pairs, an odd width gets a zero.
inline Eigen::Index bf16_padded_width(Eigen::Index width) { return (width + 1) / 2 * 2; }
// Rows of A in bf16, row-major, each row padded with zeros to bf16_padded_width.
std::vector<std::uint16_t> to_bf16_rows(const Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>& a);

// The tokens (width x P, column per token) in bf16, laid out for the kernel: for each pair of
// depths (2i, 2i + 1), every token's two values side by side; tokens padded with zeros to a
// multiple of 32, depth to bf16_padded_width.
struct Bf16Tokens {
  Eigen::Index tokens = 0, padded_tokens = 0, pairs = 0;
  std::vector<std::uint16_t> values;
};
Bf16Tokens to_bf16_tokens(const Eigen::MatrixXf& h);

// `count` rows of to_bf16_rows output starting at `a` times the tokens, into y (count x
// tokens, row-major).
void bf16_products(const std::uint16_t* a, Eigen::Index count, const Bf16Tokens& h, float* y);

}  // namespace pwmerge::detail

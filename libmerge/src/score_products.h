// The router's products A h by pwmerge's own AVX-512 kernels, picked at run time:
//  * f32: A and the tokens in fp32, one FMA per term (AVX-512F). OpenBLAS, which the router uses
//    elsewhere, runs its AVX2 kernels where OPENBLAS_CORETYPE pins them, at half this CPU's rate.
//  * bf16 (the optional lower-precision score): A and the tokens rounded to bf16 (round to
//    nearest even) and summed two terms at a time in fp32 by AVX512-BF16's vdpbf16ps.
//
// Contract:
//  * cpu_has_avx512f() / cpu_has_avx512_bf16() say whether this CPU runs each kernel; the
//    kernels must only be called when it does (the router falls back to OpenBLAS for f32 and
//    refuses bf16 elsewhere).
//  * Each entry of a result is its sum over the depth, in depth order, in one fp32 lane (the
//    kernels block the depth but carry each sum on): the same bits for any band of rows and
//    any thread, on a given CPU.
//  * bf16: rounding the inputs is the only approximation; products of two bf16 values are exact
//    in fp32 (tests compare with a double sum of the rounded inputs).
#pragma once

#include <Eigen/Dense>

#include <cstdint>
#include <vector>

namespace pwmerge::detail {

bool cpu_has_avx512f();
bool cpu_has_avx512_bf16();

// Whether the router's f32 products use f32_products (this CPU has AVX-512F) or OpenBLAS.
// Tests switch it to run both paths on one machine; nothing else may.
bool router_uses_own_f32_kernel();
void set_router_uses_own_f32_kernel_for_testing(bool use);

// The tokens (width x P, column per token) transposed for the f32 kernel: depth-major, each
// depth's P values side by side, tokens padded with zeros to a multiple of 32.
struct F32Tokens {
  Eigen::Index tokens = 0, padded_tokens = 0, depth = 0;
  std::vector<float> values;
};
F32Tokens to_f32_tokens(const Eigen::MatrixXf& h);

// `count` rows of a row-major float matrix (row stride h.depth) starting at `a` times the
// tokens, into y (count x tokens, row-major).
void f32_products(const float* a, Eigen::Index count, const F32Tokens& h, float* y);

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

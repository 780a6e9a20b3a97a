// concatenated_adapter.h — a concatenation merge's adapter tensors, straight from the files.
//
// A concatenation merge (Merge::concatenation_coefficients: WA, TA, a routing decision) has,
// for every module, the update B = [c_1 B_1 .. c_K B_K], A = [A_1; ..; A_K] over the experts
// with c_t != 0 (weighted_factor_sum). As PEFT tensors that is lora_A = the experts' lora_A
// stacked by rows and lora_B = their lora_B side by side, with lambda c_t scale_t applied to
// lora_B (to lora_A for fan_in_fan_out modules, whose B_t is scale_t lora_A^T). These are
// written here in one pass over the decoded file values: the general route (double-precision
// factors, a scaled copy per lambda, transposes, then the cast) made five passes over twice the
// bytes; without it an 18-expert WA adapter takes 1.0 CPU-seconds instead of 1.45.
//
// Contract
//  * Bit for bit the general route's bytes: each scaled entry is fl32(lambda (c_t (scale_t x))),
//    the products taken in double in that order as the general route takes them; each unscaled
//    entry is fl32(x), which is x for f32, bf16 and f16 files.
//  * One (lora_A, lora_B) pair of row-major f32 tensors per lambda, in the order given.
//  * Factors are read and checked as ExpertBank::load reads them (kNumeric on NaN or Inf, naming
//    the expert's file and tensor), in the same order; experts with c_t = 0 are not read.
#pragma once

#include <pwmerge/bank.h>

#include "fold.h"

#include <cstddef>
#include <span>
#include <utility>
#include <vector>

namespace pwmerge::detail {

using FactorBytes = std::pair<Buffer, Buffer>;  // (lora_A, lora_B)

std::vector<FactorBytes> concatenated_adapter_factors(const ExpertBank& bank, const BankModule& module,
                                                      const std::vector<double>& coefficients, std::span<const double> lambdas);

}  // namespace pwmerge::detail

// pwmerge/merge.h — a configured merge of one bank: the one object the compiler runs.
//
// Every way pwmerge merges (the static operators, SSR-Merge, the context-guided merge of a
// routing decision) is configured into a Merge for one bank. It plans each module's rank,
// computes each module's update before lambda, and writes its own manifest record. Rank and
// update come from the same object, so the shapes an adapter's header is planned with and the
// factors written agree by construction (the compiler asserts it: a mismatch is a bug).
//
// Contract
//  * update() is called concurrently from worker threads: it must be thread-safe and
//    deterministic (the same bytes whatever the thread count or module order).
//  * rank(m) is the rank of update(m).low_rank when the update is low rank; for dense updates
//    the compiler truncates to it. The default is the Core Space rank min(sum r_t, m, n).
//  * A Merge refers to the bank (and statistics or decision) it was made from; those outlive it.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/core_space.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/low_rank.h>

#include <cstdint>
#include <optional>
#include <vector>

namespace pwmerge {

// min(sum_t r_t, m, n): the rank of any update expressed in the module's Core Space.
std::uint64_t core_space_rank(const BankModule& module);
// About the bytes a Core Space merge of the module holds at its peak: the K p x q cores (unless
// the operator forms them one at a time, Cores::kFactorsOnly) and their factors, the stacks, the
// bases, a few core-sized work matrices and the result.
std::uint64_t core_space_working_set(const BankModule& module, Cores cores = Cores::kFormed);

class Merge {
 public:
  virtual ~Merge() = default;
  virtual ModuleUpdate update(const BankModule& module) const = 0;
  virtual std::uint64_t rank(const BankModule& module) const { return core_space_rank(module); }
  // The method and its parameters, as the manifest's "merge" records them (lambda is added per
  // output by the compiler).
  virtual Json record() const = 0;
  // Whether updates are dense m x n matrices (nonlinear weight-space merges): the compiler then
  // holds one module per worker instead of a window of them.
  virtual bool dense_updates() const { return false; }
  // About the bytes update(module) holds at its peak. The compiler runs modules concurrently only
  // while their sum stays within its memory budget (CompileOptions::memory_budget), so this
  // bounds a compile's memory whatever the number of threads. Default: a Core Space merge's.
  virtual std::uint64_t working_set_bytes(const BankModule& module) const { return core_space_working_set(module); }
  // Set when every update is the experts' factors concatenated, scaled by one coefficient per
  // expert: update(m).low_rank == weighted_factor_sum(bank, m, c) for every module, c one entry
  // per bank expert (the linear merges, a routing decision). The compiler then writes an
  // adapter straight from the experts' files (the same bytes, a fraction of the work).
  virtual std::optional<std::vector<double>> concatenation_coefficients() const { return std::nullopt; }
};

}  // namespace pwmerge

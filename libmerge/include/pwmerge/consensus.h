// pwmerge/consensus.h — the sign election and disjoint combination of the TIES family.
//
// Given each expert's sparsified matrix X_t (zeros where it was trimmed or dropped) and its
// weight w_t, every entry elects a sign s and combines the values that carry it:
//   kUnweightedMass   s = sign(sum_t X_t)          agreement tested on X_t   (TIES, PEFT)
//   kUnweightedCount  s = sign(sum_t sign(X_t))    agreement tested on X_t   (TIES --sign-method count)
//   kWeighted         s = sign(sum_t w_t X_t)      agreement tested on w_t X_t   (mergekit's consensus "sum")
// with a zero sum electing +1 and zeros never agreeing, then
//   kCount            sum_agree w_t X_t / #agree   (TIES's disjoint mean; PEFT's ties and dare_ties)
//   kAgreeingWeights  sum_agree w_t X_t / sum_agree w_t, a zero sum dividing by 1 (mergekit, normalize: true)
//   kNone             sum_agree w_t X_t            (mergekit, normalize: false)
// Entries no expert touches stay 0.
//
// Contract: deterministic (sums in expert order); inputs one shape (asserted), one weight each,
// finite entries. ConsensusMerge streams the computation in one pass over the experts, so a
// caller need not hold the K sparsified matrices, nor form them twice: for each sign of the
// ballot it keeps the sum of the contributions that carry it, their number and their weights,
// and the sign elected at the end picks one side. Each side adds exactly the terms the
// definition adds (the agreeing ones), in expert order, so the result is bit for bit that of
// voting with every X_t and then agreeing with every X_t again.
#pragma once

#include <Eigen/Dense>

#include <cstdint>
#include <vector>

namespace pwmerge {

enum class Election { kUnweightedMass, kUnweightedCount, kWeighted };
enum class Divisor { kCount, kAgreeingWeights, kNone };

struct ConsensusCounts {
  std::int64_t touched = 0;    // entries with any nonzero value
  std::int64_t conflicts = 0;  // of those, entries with values of both signs (as elected on)
  std::int64_t nonzero = 0;    // nonzero merged entries
};

class ConsensusMerge {
 public:
  ConsensusMerge(Eigen::Index rows, Eigen::Index cols, Election election, Divisor divisor);
  // Each expert's X_t and w_t once, in expert order.
  void add(const Eigen::MatrixXd& x, double weight);
  // The same a column at a time: column j of X_t in x[0, rows). Every column of every expert is
  // added once, the experts in the same order for every column; columns in any order.
  void add_column(Eigen::Index j, const double* x, double weight);
  Eigen::MatrixXd result(ConsensusCounts* counts) const;

 private:
  // The ballots of one sign: sum_t w_t X_t over them, how many, and (kAgreeingWeights) sum_t w_t.
  struct Side {
    Eigen::MatrixXd sum, count, weight;
  };
  Election election_;
  Divisor divisor_;
  Eigen::MatrixXd mass_;  // sum_t ballot_t (elections by mass); empty for kUnweightedCount
  Side positive_, negative_;
};

Eigen::MatrixXd consensus_merge(const std::vector<Eigen::MatrixXd>& sparse, const std::vector<double>& weights, Election election,
                                Divisor divisor, ConsensusCounts* counts);

}  // namespace pwmerge

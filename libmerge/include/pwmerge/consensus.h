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
// Contract: deterministic (sums in expert order); inputs one shape (asserted), one weight each.
// ConsensusMerge streams the same computation in two passes over the experts (vote with every
// X_t, then agree with every X_t again, in the same order), so a caller need not hold all K
// sparsified matrices at once: the result is bit for bit consensus_merge()'s.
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
  // Pass 1: each expert's X_t and w_t, in expert order.
  void vote(const Eigen::MatrixXd& x, double weight);
  // Pass 2, after every vote: the same X_t and w_t in the same order.
  void agree(const Eigen::MatrixXd& x, double weight);
  Eigen::MatrixXd result(ConsensusCounts* counts) const;

 private:
  double ballot(double x, double weight) const { return election_ == Election::kWeighted ? weight * x : x; }

  Election election_;
  Divisor divisor_;
  Eigen::MatrixXd mass_;                                 // sum_t ballot_t
  Eigen::MatrixXi votes_;                                // sum_t sign(ballot_t)
  Eigen::Matrix<unsigned char, Eigen::Dynamic, Eigen::Dynamic> signs_;  // bit 1: a positive ballot, bit 2: a negative one
  Eigen::MatrixXd sum_, agreeing_weight_;
  Eigen::MatrixXi agreeing_;
};

Eigen::MatrixXd consensus_merge(const std::vector<Eigen::MatrixXd>& sparse, const std::vector<double>& weights, Election election,
                                Divisor divisor, ConsensusCounts* counts);

}  // namespace pwmerge

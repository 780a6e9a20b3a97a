// The experts' matrices of one module after a sparsifying step (a random drop, a magnitude
// band), with how much each kept, and the two ways the sparsifying operators combine them:
// the weighted sum and a consensus (consensus.h). Shared by dare, della and breadcrumbs.
#pragma once

#include <pwmerge/consensus.h>
#include <pwmerge/counter_rng.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <vector>

namespace pwmerge {

struct Sparsified {
  std::vector<Eigen::MatrixXd> tensors;
  std::vector<double> kept_fraction;  // per expert, in input order

  // sum_t w_t X_t; diagnostics: kept_fraction_per_expert, output_nonzero_fraction.
  Eigen::MatrixXd weighted_sum(const std::vector<double>& weights, Json* diagnostics) const {
    Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(tensors.front().rows(), tensors.front().cols());
    for (std::size_t t = 0; t < tensors.size(); ++t) merged += weights[t] * tensors[t];
    if (diagnostics) *diagnostics = stats(static_cast<double>((merged.array() != 0).count()) / static_cast<double>(merged.size()));
    return merged;
  }
  // consensus_merge(); diagnostics add sign_conflict_fraction.
  Eigen::MatrixXd consensus(const std::vector<double>& weights, Election election, Divisor divisor, Json* diagnostics) const {
    ConsensusCounts counts;
    Eigen::MatrixXd merged = consensus_merge(tensors, weights, election, divisor, &counts);
    if (diagnostics) {
      *diagnostics = stats(static_cast<double>(counts.nonzero) / static_cast<double>(merged.size()));
      (*diagnostics)["sign_conflict_fraction"] =
          counts.touched ? static_cast<double>(counts.conflicts) / static_cast<double>(counts.touched) : 0.0;
    }
    return merged;
  }

 private:
  Json stats(double output_nonzero_fraction) const {
    return {{"kept_fraction_per_expert", kept_fraction}, {"output_nonzero_fraction", output_nonzero_fraction}};
  }
};

// Entry (i, j) of x kept iff stream.uniform(i * cols + j) < p(i, j), the rest 0: the random drop
// of dare (p = density) and della (p by magnitude rank). Survivors are then rescaled: by
// 1 / p(i, j) (kInverse); all by ||x||_1 / ||kept||_1 (kL1, mergekit's rescale, skipped when
// either norm is below 1e-7); or not at all (kNone).
template <typename Probability>
Eigen::MatrixXd keep_with_probability(const Eigen::MatrixXd& x, const CounterStream& stream, Probability&& p, Rescale rescale,
                                      Eigen::Index* kept) {
  Eigen::MatrixXd out = Eigen::MatrixXd::Zero(x.rows(), x.cols());
  Eigen::Index count = 0;
  for (Eigen::Index i = 0; i < x.rows(); ++i)
    for (Eigen::Index j = 0; j < x.cols(); ++j) {
      const double keep = p(i, j);
      if (stream.uniform(static_cast<std::uint64_t>(i * x.cols() + j)) < keep) {
        out(i, j) = rescale == Rescale::kInverse ? x(i, j) / keep : x(i, j);
        ++count;
      }
    }
  if (rescale == Rescale::kL1) {
    const double before = x.cwiseAbs().sum(), after = out.cwiseAbs().sum();
    if (before >= 1e-7 && after >= 1e-7) out *= before / after;
  }
  if (kept) *kept = count;
  return out;
}

// `step(X_t, stream_t, &kept)` for every matrix of `in`, each with the counter stream of its
// (seed, module, expert, space) (counter_rng.h; deterministic steps ignore it).
template <typename Step>
Sparsified sparsify_each(const OperatorInput& in, std::uint64_t seed, Step&& step) {
  Sparsified s;
  for (std::size_t t = 0; t < in.tensors.size(); ++t) {
    const CounterStream stream(seed, in.module, in.experts[t], static_cast<std::uint32_t>(in.space));
    Eigen::Index kept = 0;
    s.tensors.push_back(step(in.tensors[t], stream, &kept));
    s.kept_fraction.push_back(static_cast<double>(kept) / static_cast<double>(in.tensors[t].size()));
  }
  return s;
}

}  // namespace pwmerge

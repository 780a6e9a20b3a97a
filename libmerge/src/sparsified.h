// The experts' matrices of one module taken through a sparsifying step (a random drop, a
// magnitude band) one at a time, and combined as each is produced in one of the two ways the
// sparsifying operators combine them: the weighted sum, or a consensus (consensus.h). Only one
// sparsified matrix exists at a time, and the matrices themselves come from the operator's input
// or, where the compiler left Core Space cores unformed, from their factors one at a time
// (core_matrices.h). Shared by dare, della and breadcrumbs.
//
// Diagnostics: kept_fraction_per_expert and output_nonzero_fraction; the consensus adds
// sign_conflict_fraction.
#pragma once

#include "core_matrices.h"

#include <pwmerge/consensus.h>
#include <pwmerge/counter_rng.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <optional>
#include <vector>

namespace pwmerge {

// `step(X_t, stream_t, &kept)` for every matrix of `in`, in expert order, each with the counter
// stream of its (seed, module, expert, space) (counter_rng.h; deterministic steps ignore it),
// and `take(t, sparsified)` on each result. Returns each expert's kept fraction.
template <typename Step, typename Take>
std::vector<double> sparsify_each(const OperatorInput& in, std::uint64_t seed, Step&& step, Take&& take) {
  return visit_matrices(in, [&](auto& matrices) {
    std::vector<double> kept_fraction;
    for (std::size_t t = 0; t < matrices.size(); ++t) {
      const CounterStream stream(seed, in.module, in.experts[t], static_cast<std::uint32_t>(in.space));
      Eigen::Index kept = 0;
      const Eigen::MatrixXd& x = matrices.whole(t);
      take(t, step(x, stream, &kept));
      kept_fraction.push_back(static_cast<double>(kept) / static_cast<double>(x.size()));
    }
    return kept_fraction;
  });
}

namespace detail {
inline Json sparsified_stats(std::vector<double> kept_fraction, double output_nonzero_fraction) {
  return {{"kept_fraction_per_expert", std::move(kept_fraction)}, {"output_nonzero_fraction", output_nonzero_fraction}};
}
}  // namespace detail

// sum_t w_t X_t over the sparsified matrices, in expert order.
template <typename Step>
Eigen::MatrixXd sparsified_sum(const OperatorInput& in, std::uint64_t seed, Step&& step, Json* diagnostics) {
  Eigen::MatrixXd merged;
  std::vector<double> kept = sparsify_each(in, seed, step, [&](std::size_t t, const Eigen::MatrixXd& x) {
    if (t == 0) merged = Eigen::MatrixXd::Zero(x.rows(), x.cols());
    merged += in.weights[t] * x;
  });
  if (diagnostics)
    *diagnostics = detail::sparsified_stats(std::move(kept), static_cast<double>((merged.array() != 0).count()) / static_cast<double>(merged.size()));
  return merged;
}

// consensus_merge() of the sparsified matrices, streamed (ConsensusMerge).
template <typename Step>
Eigen::MatrixXd sparsified_consensus(const OperatorInput& in, std::uint64_t seed, Step&& step, Election election, Divisor divisor,
                                     Json* diagnostics) {
  std::optional<ConsensusMerge> consensus;
  std::vector<double> kept = sparsify_each(in, seed, step, [&](std::size_t t, const Eigen::MatrixXd& x) {
    if (t == 0) consensus.emplace(x.rows(), x.cols(), election, divisor);
    consensus->add(x, in.weights[t]);
  });
  ConsensusCounts counts;
  Eigen::MatrixXd merged = consensus->result(&counts);
  if (diagnostics) {
    *diagnostics = detail::sparsified_stats(std::move(kept), static_cast<double>(counts.nonzero) / static_cast<double>(merged.size()));
    (*diagnostics)["sign_conflict_fraction"] = counts.touched ? static_cast<double>(counts.conflicts) / static_cast<double>(counts.touched) : 0.0;
  }
  return merged;
}

// Entry (i, j) of x kept iff stream.uniform(i * cols + j) < p(i, j), the rest 0: the random drop
// of dare (p = density) and della (p by magnitude rank). Survivors are then rescaled: by
// 1 / p(i, j) (kInverse); all by ||x||_1 / ||kept||_1 (kL1, mergekit's rescale, skipped when
// either norm is below 1e-7); or not at all (kNone).
template <typename Probability>
Eigen::MatrixXd keep_with_probability(const Eigen::MatrixXd& x, const CounterStream& stream, Probability&& p, Rescale rescale,
                                      Eigen::Index* kept) {
  Eigen::MatrixXd out = Eigen::MatrixXd::Zero(x.rows(), x.cols());
  Eigen::Index count = 0;
  // In storage order (column by column): each entry's draw depends only on its own counter, so
  // the order changes nothing but the memory traffic.
  for (Eigen::Index j = 0; j < x.cols(); ++j)
    for (Eigen::Index i = 0; i < x.rows(); ++i) {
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

}  // namespace pwmerge

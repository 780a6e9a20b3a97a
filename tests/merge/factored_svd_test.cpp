// The routes that make Core Space cost grow with the bank no faster than it must (issue 16),
// each against the dense computation it replaces: the SVD of a core from its factors against
// the dense SVD of the core, TSV and ISO-CTS with factors against without, and the linear-time
// magnitude band against a full sort in the strict order.
#include "util/test_util.h"

#include "magnitude_order.h"

#include <pwmerge/core_space.h>
#include <pwmerge/nonlinear_operators.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <random>
#include <utility>
#include <vector>

namespace pwmerge::test {
namespace {

// Columns j of `a` and `b` agree up to rounding, and so do the singular values; the columns
// compared are those of singular values above `floor` relative to the largest (the rest span
// the null space, where any orthonormal basis is an SVD).
void expect_same_svd(const ThinSvd& factored, const ThinSvd& dense, Eigen::Index rank) {
  ASSERT_GE(factored.s.size(), rank);
  const double top = dense.s(0);
  for (Eigen::Index j = 0; j < rank; ++j) {
    EXPECT_NEAR(factored.s(j), dense.s(j), 1e-12 * top) << "sigma_" << j;
    // Subspaces to the sign convention: the same vector, not just the same line.
    EXPECT_LT((factored.u.col(j) - dense.u.col(j)).norm(), 1e-9) << "u_" << j;
    EXPECT_LT((factored.v.col(j) - dense.v.col(j)).norm(), 1e-9) << "v_" << j;
  }
  for (Eigen::Index j = rank; j < factored.s.size(); ++j) EXPECT_LT(factored.s(j), 1e-12 * top) << "sigma_" << j << " of a null direction";
  const Eigen::Index k = factored.u.cols();
  EXPECT_LT((factored.u.transpose() * factored.u - Eigen::MatrixXd::Identity(k, k)).norm(), 1e-12);
  EXPECT_LT((factored.v.transpose() * factored.v - Eigen::MatrixXd::Identity(k, k)).norm(), 1e-12);
}

TEST(FactoredSvd, EqualsTheDenseSvdOfTheProductAtSeveralRanks) {
  for (const Eigen::Index k : {1, 2, 5, 8, 24}) {
    const LowRankUpdate f{random_matrix(40, k, 11 + static_cast<std::uint64_t>(k)), random_matrix(k, 30, 91 + static_cast<std::uint64_t>(k))};
    const Eigen::MatrixXd dense = f.b * f.a;
    const ThinSvd factored = factored_svd(f);
    EXPECT_EQ(factored.s.size(), k);
    expect_same_svd(factored, thin_svd(dense), k);
    // And it is an SVD of B A, reconstructing it to rounding.
    EXPECT_LT((factored.u * factored.s.asDiagonal() * factored.v.transpose() - dense).norm(), 1e-12 * dense.norm()) << k;
  }
}

TEST(FactoredSvd, RankDeficientFactorsGiveZeroSingularValuesAndTheSameLeadingTriplets) {
  // Four columns of B spanning three directions: B A has rank 3.
  Eigen::MatrixXd b = random_matrix(36, 4, 5);
  b.col(3) = 0.5 * b.col(0) - 2.0 * b.col(2);
  const LowRankUpdate f{b, random_matrix(4, 28, 6)};
  expect_same_svd(factored_svd(f), thin_svd(f.b * f.a), 3);
  // A zero factor: every singular value 0.
  const LowRankUpdate zero{Eigen::MatrixXd::Zero(20, 3), random_matrix(3, 20, 7)};
  EXPECT_EQ(factored_svd(zero).s.norm(), 0.0);
}

TEST(FactoredSvd, CoresOfIdenticalAndOfRealisticExpertsMatchTheirDenseSvd) {
  // Identical experts: one core repeated; each core's own SVD is still unique.
  const ExpertFactors e{random_matrix(48, 4, 21), random_matrix(4, 40, 22)};
  const CoreSpace identical = build_core_space({e, e, e});
  for (std::size_t t = 0; t < 3; ++t) {
    EXPECT_EQ(identical.cores[t], identical.factors[t].b * identical.factors[t].a);
    expect_same_svd(factored_svd(identical.factors[t]), thin_svd(identical.cores[t]), 4);
  }
  // Mixed ranks, where the Core Space is R = 14 wide.
  std::vector<ExpertFactors> mixed;
  for (const Eigen::Index r : {2, 4, 8}) mixed.push_back({random_matrix(48, r, 30 + static_cast<std::uint64_t>(r)), random_matrix(r, 40, 60 + static_cast<std::uint64_t>(r))});
  const CoreSpace space = build_core_space(mixed);
  for (std::size_t t = 0; t < mixed.size(); ++t) {
    EXPECT_EQ(space.cores[t], space.factors[t].b * space.factors[t].a) << "the cores are the factors' products, bit for bit";
    // The factors are U_B^T B_t and A_t V_A, read off the QR rather than multiplied out.
    EXPECT_LT((space.factors[t].b - space.u_b.transpose() * mixed[t].b).norm(), 1e-13 * mixed[t].b.norm()) << t;
    EXPECT_LT((space.factors[t].a - mixed[t].a * space.v_a).norm(), 1e-13 * mixed[t].a.norm()) << t;
    expect_same_svd(factored_svd(space.factors[t]), thin_svd(space.cores[t]), mixed[t].b.cols());
  }
}

TEST(FactoredSvd, TsvAndIsoCtsWithFactorsEqualTheDenseRoute) {
  std::vector<ExpertFactors> experts;
  for (std::uint64_t t = 0; t < 4; ++t) experts.push_back({random_matrix(64, 6, 100 + t), random_matrix(6, 56, 200 + t)});
  const CoreSpace space = build_core_space(experts);
  SpectrumStats dense_stats, factored_stats;
  // TSV keeps floor(24 / 4) = 6 triplets per core: exactly each core's rank.
  const Eigen::MatrixXd tsv_dense = tsv_merge(space.cores, &dense_stats);
  const Eigen::MatrixXd tsv_factored = tsv_merge(space.cores, &factored_stats, &space.factors);
  EXPECT_LT((tsv_factored - tsv_dense).norm(), 1e-10 * tsv_dense.norm());
  for (std::size_t i = 0; i < dense_stats.singular_values.size(); ++i)
    EXPECT_NEAR(factored_stats.singular_values[i], dense_stats.singular_values[i], 1e-12 * dense_stats.singular_values[0]);
  // ISO-CTS at common_fraction 0.5: 12 common dims and 3 task-specific ones per expert, within
  // each residual's rank.
  const Eigen::MatrixXd iso_dense = iso_cts_merge(space.cores, 0.5, &dense_stats);
  const Eigen::MatrixXd iso_factored = iso_cts_merge(space.cores, 0.5, &factored_stats, &space.factors);
  EXPECT_EQ(factored_stats.common_dims, 12);
  EXPECT_LT((iso_factored - iso_dense).norm(), 1e-10 * iso_dense.norm());
  EXPECT_NEAR(factored_stats.isotropic_value, dense_stats.isotropic_value, 1e-12 * dense_stats.isotropic_value);
}

TEST(FactoredSvd, TsvKeepsTheDenseRouteWhereItKeepsMoreTripletsThanACoreHas) {
  // Ranks 2 and 10: q = 12, floor(12 / 2) = 6 triplets each, more than the first core's rank 2.
  // Its four further vectors (singular value 0) are the dense SVD's arbitrary null-space basis,
  // which the polar factors then mix into every direction: that core must take the dense route
  // (its factors hold only 2 triplets), the second its factors. Equal to rounding, not to O(1).
  const std::vector<ExpertFactors> experts = {{random_matrix(30, 2, 1), random_matrix(2, 30, 2)}, {random_matrix(30, 10, 3), random_matrix(10, 30, 4)}};
  const CoreSpace space = build_core_space(experts);
  SpectrumStats stats;
  const Eigen::MatrixXd dense = tsv_merge(space.cores, &stats);
  EXPECT_LT((tsv_merge(space.cores, &stats, &space.factors) - dense).norm(), 1e-10 * dense.norm());
}

// The band by brute force: every entry ranked by (magnitude descending, flat index ascending).
Eigen::MatrixXd sorted_band(const Eigen::MatrixXd& x, Eigen::Index first, Eigen::Index last) {
  std::vector<Eigen::Index> order(static_cast<std::size_t>(x.size()));
  std::iota(order.begin(), order.end(), Eigen::Index{0});
  auto value = [&](Eigen::Index flat) { return x(flat / x.cols(), flat % x.cols()); };
  std::sort(order.begin(), order.end(), [&](Eigen::Index a, Eigen::Index b) {
    return std::abs(value(a)) != std::abs(value(b)) ? std::abs(value(a)) > std::abs(value(b)) : a < b;
  });
  Eigen::MatrixXd kept = Eigen::MatrixXd::Zero(x.rows(), x.cols());
  for (Eigen::Index k = first; k < last; ++k) {
    const Eigen::Index flat = order[static_cast<std::size_t>(k)];
    kept(flat / x.cols(), flat % x.cols()) = value(flat);
  }
  return kept;
}

TEST(MagnitudeBand, EqualsAFullSortInTheStrictOrderWithManyTies) {
  // Integers -3..3 on a 5 x 7 matrix: every magnitude repeats, zeros included, so every band
  // boundary falls among ties broken by the row-major index.
  Eigen::MatrixXd x(5, 7);
  for (Eigen::Index i = 0; i < x.rows(); ++i)
    for (Eigen::Index j = 0; j < x.cols(); ++j) x(i, j) = static_cast<double>((i * 7 + j * 3) % 7) - 3.0;
  for (Eigen::Index first = 0; first <= x.size(); ++first)
    for (Eigen::Index last = first; last <= x.size(); ++last)
      ASSERT_EQ(detail::MagnitudeBand(x, first, last).select(x), sorted_band(x, first, last)) << first << ".." << last;
  // magnitude_band and magnitude_trim are the public faces of the same selection.
  EXPECT_EQ(magnitude_band(x, 4, 9), sorted_band(x, 4, 13));
  EXPECT_EQ(magnitude_trim(x, 0.3), sorted_band(x, 0, 10));
}

// magnitude_at against a full sort, on inputs large enough for its histogram passes: spread over
// many exponents (with zeros and subnormals), all in one exponent and differing only in the
// lowest mantissa bits (every digit below the top one is needed), and all equal.
TEST(MagnitudeAt, EqualsTheSortedPositionOnInputsThatReachEveryDigit) {
  std::mt19937_64 rng(7);
  std::vector<std::vector<double>> inputs(3);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  for (int i = 0; i < 20000; ++i) {
    const double v = std::ldexp(unit(rng), static_cast<int>(rng() % 80) - 40);
    inputs[0].push_back(i % 97 == 0 ? 0.0 : i % 89 == 0 ? 5e-320 : i % 7 == 0 ? std::round(v * 8) / 8 : v);
  }
  for (int i = 0; i < 20000; ++i) inputs[1].push_back(std::bit_cast<double>(std::bit_cast<std::uint64_t>(1.5) + (rng() % 5000)));
  inputs[2].assign(9000, 0.25);
  for (auto& in : inputs) {
    for (double& v : in) v = std::abs(v);
    std::vector<double> sorted = in;
    std::sort(sorted.begin(), sorted.end(), std::greater<>());
    for (const std::size_t k : {std::size_t{0}, std::size_t{1}, in.size() / 5, in.size() / 2, in.size() - 1}) {
      const detail::RankedMagnitude r = detail::magnitude_at(in, static_cast<Eigen::Index>(k));
      EXPECT_EQ(std::bit_cast<std::uint64_t>(r.magnitude), std::bit_cast<std::uint64_t>(sorted[k])) << k;
      EXPECT_EQ(r.larger, std::count_if(in.begin(), in.end(), [&](double m) { return m > sorted[k]; })) << k;
    }
  }
}

// An input whose evenly spaced sample is unlike the whole: every entry the sample takes is large
// and the rest small, so a bracket guessed from the sample misses most positions and the radix
// route answers them. Both routes must give the sorted position.
TEST(MagnitudeAt, EqualsTheSortedPositionWhereTheSampleMisleads) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (const std::size_t stride : {std::size_t{19}, std::size_t{33}}) {  // 20,000 entries sample every 19th; 33,000 every 33rd
    std::vector<double> in(stride * 1000 + stride / 2);
    for (std::size_t i = 0; i < in.size(); ++i) in[i] = i % stride == 0 ? 1e6 + static_cast<double>(i % 7) : unit(rng) - 0.5;
    std::vector<double> sorted(in.size());
    std::transform(in.begin(), in.end(), sorted.begin(), [](double v) { return std::abs(v); });
    std::sort(sorted.begin(), sorted.end(), std::greater<>());
    for (const std::size_t k : {std::size_t{0}, std::size_t{500}, std::size_t{1200}, in.size() / 5, in.size() - 1}) {
      const detail::RankedMagnitude r = detail::magnitude_at(in, static_cast<Eigen::Index>(k));
      EXPECT_EQ(r.magnitude, sorted[k]) << stride << " " << k;
      EXPECT_EQ(r.larger, std::count_if(sorted.begin(), sorted.end(), [&](double m) { return m > sorted[k]; })) << stride << " " << k;
    }
  }
}

// Signed entries: the selection orders magnitudes, whatever the signs.
TEST(MagnitudeAt, OrdersMagnitudesOfSignedValues) {
  std::mt19937_64 rng(9);
  std::normal_distribution<double> normal;
  std::vector<double> in(30000);
  for (double& v : in) v = normal(rng);
  std::vector<double> sorted(in.size());
  std::transform(in.begin(), in.end(), sorted.begin(), [](double v) { return std::abs(v); });
  std::sort(sorted.begin(), sorted.end(), std::greater<>());
  for (const std::size_t k : {std::size_t{0}, std::size_t{6000}, std::size_t{29999}})
    EXPECT_EQ(detail::magnitude_at(in, static_cast<Eigen::Index>(k)).magnitude, sorted[k]) << k;
}

TEST(MagnitudeBand, EqualsAFullSortOnALargeMatrixWithTies) {
  // 90 x 110 entries: the radix selection's histogram route, with exact ties (values rounded to
  // eighths) across band boundaries.
  std::mt19937_64 rng(11);
  std::normal_distribution<double> normal;
  Eigen::MatrixXd x(90, 110);
  for (Eigen::Index i = 0; i < x.size(); ++i) x.data()[i] = i % 3 == 0 ? std::round(normal(rng) * 8) / 8 : normal(rng);
  for (const auto& [first, last] : std::vector<std::pair<Eigen::Index, Eigen::Index>>{{0, 1980}, {0, 9899}, {150, 4000}, {4000, 4001}, {0, x.size()}})
    EXPECT_EQ(detail::MagnitudeBand(x, first, last).select(x), sorted_band(x, first, last)) << first << ".." << last;
}

}  // namespace
}  // namespace pwmerge::test

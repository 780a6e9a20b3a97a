// TIES, ISO-C, ISO-CTS and TSV against the oracles of reference/algorithms.md, hand-worked
// cases and properties computed independently here.
#include "util/test_util.h"

#include <pwmerge/core_space.h>
#include <pwmerge/methods.h>
#include <pwmerge/nonlinear_operators.h>

#include <gtest/gtest.h>

#include <bit>
#include <cstdint>
#include <string>
#include <vector>

namespace pwmerge::test {
namespace {

Eigen::MatrixXd mat(Eigen::Index r, Eigen::Index c, std::initializer_list<double> values) {
  Eigen::MatrixXd m(r, c);
  auto it = values.begin();
  for (Eigen::Index i = 0; i < r; ++i)
    for (Eigen::Index j = 0; j < c; ++j) m(i, j) = *it++;
  return m;
}

Eigen::VectorXd singular_values(const Eigen::MatrixXd& m) { return Eigen::JacobiSVD<Eigen::MatrixXd>(m).singularValues(); }

Eigen::MatrixXd random_orthogonal(Eigen::Index n, std::uint64_t seed) {
  Eigen::HouseholderQR<Eigen::MatrixXd> qr(random_matrix(n, n, seed));
  return qr.householderQ();
}

TEST(Ties, HandWorkedMassVersusCount) {
  // density 1: nothing trimmed. Entry (0,0): 3, -1, -1 -> mass +1 elects +, count elects -.
  const std::vector<Eigen::MatrixXd> t = {mat(1, 2, {3, 2}), mat(1, 2, {-1, 4}), mat(1, 2, {-1, 0})};
  TiesStats stats;
  const Eigen::MatrixXd mass = ties_merge(t, 1.0, SignMethod::kMass, &stats);
  EXPECT_DOUBLE_EQ(mass(0, 0), 3.0);        // only the agreeing +3
  EXPECT_DOUBLE_EQ(mass(0, 1), 3.0);        // (2 + 4) / 2: the zero does not count
  EXPECT_DOUBLE_EQ(stats.sign_conflict_fraction, 0.5);
  const Eigen::MatrixXd count = ties_merge(t, 1.0, SignMethod::kCount, nullptr);
  EXPECT_DOUBLE_EQ(count(0, 0), -1.0);      // mean of -1, -1
  EXPECT_DOUBLE_EQ(count(0, 1), 3.0);
}

TEST(Ties, TrimKeepsExactlyFloorDensityNumelWithLowerIndexOnTies) {
  // Magnitudes 5,1,1,1,1,2 (row-major); density 0.5 keeps 3: the 5, the 2 and the first 1.
  const Eigen::MatrixXd x = mat(2, 3, {5, 1, -1, 1, 1, 2});
  const Eigen::MatrixXd out = ties_merge({x}, 0.5, SignMethod::kMass, nullptr);
  EXPECT_EQ(out, mat(2, 3, {5, 1, 0, 0, 0, 2}));
  // density 0.34 of 6 entries = 2.04 -> 2 kept.
  EXPECT_EQ((ties_merge({x}, 0.34, SignMethod::kMass, nullptr).array() != 0).count(), 2);
}

TEST(Ties, IdenticalExpertsReturnTheTrimmedUpdate) {
  const Eigen::MatrixXd x = random_matrix(7, 9, 3);
  const Eigen::MatrixXd alone = ties_merge({x}, 0.2, SignMethod::kMass, nullptr);
  const Eigen::MatrixXd three = ties_merge({x, x, x}, 0.2, SignMethod::kMass, nullptr);
  EXPECT_EQ((alone.array() != 0).count(), 12);  // floor(0.2 * 63)
  EXPECT_TRUE(((three - alone).array().abs() < 1e-15).all());
  // The kept entries are the 12 largest magnitudes of x.
  std::vector<double> mags(x.data(), x.data() + x.size());
  for (auto& m : mags) m = std::abs(m);
  std::sort(mags.begin(), mags.end(), std::greater<>());
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    if (alone.data()[i] != 0) {
      EXPECT_GE(std::abs(alone.data()[i]), mags[11]);
    }
  }
}

TEST(Ties, ZeroSumElectsPlusOne) {
  const Eigen::MatrixXd x = random_matrix(3, 4, 5);
  const Eigen::MatrixXd out = ties_merge({x, Eigen::MatrixXd(-x)}, 1.0, SignMethod::kMass, nullptr);
  EXPECT_TRUE(((out - x.cwiseAbs()).array().abs() < 1e-15).all());
}

TEST(Ties, NonzeroEntriesCarryTheElectedSignAndStayBounded) {
  std::vector<Eigen::MatrixXd> t;
  for (int i = 0; i < 5; ++i) t.push_back(random_matrix(12, 10, 40 + static_cast<std::uint64_t>(i)));
  const Eigen::MatrixXd out = ties_merge(t, 0.3, SignMethod::kMass, nullptr);
  // Recompute the trimmed tensors independently (full sort) and check every entry.
  std::vector<Eigen::MatrixXd> trimmed;
  for (const auto& x : t) {
    std::vector<std::pair<double, Eigen::Index>> order;
    for (Eigen::Index i = 0; i < x.rows(); ++i)
      for (Eigen::Index j = 0; j < x.cols(); ++j) order.push_back({-std::abs(x(i, j)), i * x.cols() + j});
    std::sort(order.begin(), order.end());
    Eigen::MatrixXd k = Eigen::MatrixXd::Zero(x.rows(), x.cols());
    for (int n = 0; n < 36; ++n) k(order[n].second / x.cols(), order[n].second % x.cols()) = x(order[n].second / x.cols(), order[n].second % x.cols());
    trimmed.push_back(k);
  }
  for (Eigen::Index i = 0; i < out.rows(); ++i)
    for (Eigen::Index j = 0; j < out.cols(); ++j) {
      double mass = 0, bound = 0;
      for (const auto& k : trimmed) mass += k(i, j), bound = std::max(bound, std::abs(k(i, j)));
      if (out(i, j) != 0) {
        EXPECT_EQ(out(i, j) > 0, mass >= 0);
        EXPECT_LE(std::abs(out(i, j)), bound + 1e-15);
      }
    }
}

void expect_same_bits(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b, const std::string& what) {
  ASSERT_EQ(a.rows(), b.rows()) << what;
  ASSERT_EQ(a.cols(), b.cols()) << what;
  for (Eigen::Index i = 0; i < a.size(); ++i)
    ASSERT_EQ(std::bit_cast<std::uint64_t>(a.data()[i]), std::bit_cast<std::uint64_t>(b.data()[i])) << what << ", entry " << i;
}

// A method's registry operator on `tensors` (empty: the compiler's route for a Core Space left
// as factors, Cores::kFactorsOnly) with `factors`, every expert weighted 0.5, 0.75, 1, ...
struct Merged {
  Eigen::MatrixXd matrix;
  Json diagnostics;
};
Merged run_operator(const MethodInfo& info, const std::vector<Eigen::MatrixXd>& tensors, const std::vector<LowRankUpdate>& factors) {
  MergeOptions o;
  o.method = *info.method;
  if (info.takes("density") && info.default_of("density").is_null()) o.density = 0.3;  // breadcrumbs, della: no default
  o = o.resolved();
  std::vector<double> weights;
  std::vector<std::size_t> experts;
  for (std::size_t t = 0; t < factors.size(); ++t) {
    weights.push_back(0.5 + 0.25 * static_cast<double>(t));
    experts.push_back(t);
  }
  Merged out;
  out.matrix = info.apply(OperatorInput{tensors, weights, experts, "m", MergeSpace::kCore, nullptr, &factors}, o, &out.diagnostics);
  return out;
}

// Every method whose operator the compiler gives a Core Space left as factors (the registry's
// cores_from_factors: TIES, ISO-C, ISO-CTS, TSV and the sparsifying ones) against the same
// operator on the formed cores with their factors, as the compiler passed them before: the
// same bits and the same diagnostics. Each core is formed from its factors when needed. Shapes:
// three experts of ranks 2..4; six of ranks 4..9 (R = 39, where a product of a core's last 32
// columns alone rounded otherwise than the whole core: an earlier, panelled TIES failed here);
// and 40 rank-3 experts (R = 120: 14,400 entries a core, enough for the trim's sampled
// selection).
TEST(CoreSpaceFromFactors, EveryStreamingOperatorEqualsItsRouteOnFormedCoresBitForBit) {
  std::size_t streaming = 0;
  for (const auto& [k, rank_of] : std::vector<std::pair<int, int>>{{3, 0}, {6, 4}, {40, 3}}) {
    std::vector<ExpertFactors> experts;
    for (int t = 0; t < k; ++t) {
      const Eigen::Index r = rank_of ? rank_of + (k < 10 ? t : 0) : 2 + t;
      experts.push_back({random_matrix(150, r, 70 + 2 * t), random_matrix(r, 130, 71 + 2 * t)});
    }
    const CoreSpace held = build_core_space(experts), streamed = build_core_space(experts, Cores::kFactorsOnly);
    EXPECT_TRUE(streamed.cores.empty());
    ASSERT_EQ(held.cores.size(), experts.size());
    for (std::size_t t = 0; t < experts.size(); ++t) {
      EXPECT_EQ(streamed.factors[t].b, held.factors[t].b);
      EXPECT_EQ(streamed.factors[t].a, held.factors[t].a);
    }
    for (const MethodInfo& info : merge_methods()) {
      if (!info.cores_from_factors) continue;
      streaming += k == 3;
      const Merged a = run_operator(info, {}, streamed.factors), b = run_operator(info, held.cores, held.factors);
      expect_same_bits(a.matrix, b.matrix, info.name + ", K = " + std::to_string(k));
      EXPECT_EQ(a.diagnostics, b.diagnostics) << info.name;
      EXPECT_GT((a.matrix.array() != 0).count(), 0) << info.name;  // the merge kept something
    }
  }
  EXPECT_EQ(streaming, 13u);  // ties, iso-c, iso-cts, tsv, magnitude-prune, dare(-ties), breadcrumbs(-ties), della(-ties), cart, model-stock
}

TEST(IsoC, AllSingularValuesEqualTheMeanAndNuclearNormIsKept) {
  const std::vector<Eigen::MatrixXd> t = {random_matrix(9, 7, 1), random_matrix(9, 7, 2), random_matrix(9, 7, 3)};
  SpectrumStats stats;
  const Eigen::MatrixXd out = iso_c_merge(t, &stats);
  const Eigen::VectorXd s_in = singular_values(t[0] + t[1] + t[2]), s_out = singular_values(out);
  EXPECT_NEAR(s_out.sum(), s_in.sum(), 1e-10);
  EXPECT_LT((s_out.array() - s_in.mean()).abs().maxCoeff(), 1e-10);
  EXPECT_NEAR(stats.isotropic_value, s_in.mean(), 1e-12);
  ASSERT_EQ(stats.energy_fraction_per_expert.size(), 3u);
  const Eigen::MatrixXd sum = t[0] + t[1] + t[2];
  double shares = 0;
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(stats.energy_fraction_per_expert[i], (t[i].array() * sum.array()).sum() / sum.squaredNorm(), 1e-12);
    shares += stats.energy_fraction_per_expert[i];
  }
  EXPECT_NEAR(shares, 1.0, 1e-12);
  // Idempotent.
  EXPECT_LT((iso_c_merge({out}, nullptr) - out).norm(), 1e-10);
}

TEST(IsoCts, FractionOneIsIsoCAndOneExpertIsIsoC) {
  const std::vector<Eigen::MatrixXd> t = {random_matrix(10, 10, 4), random_matrix(10, 10, 5), random_matrix(10, 10, 6)};
  EXPECT_LT((iso_cts_merge(t, 1.0, nullptr) - iso_c_merge(t, nullptr)).norm(), 1e-10);
  const std::vector<Eigen::MatrixXd> one = {random_matrix(8, 11, 7)};
  EXPECT_LT((iso_cts_merge(one, 0.8, nullptr) - iso_c_merge(one, nullptr)).norm(), 1e-10);
}

TEST(IsoCts, SubspaceSizesAndIsotropicOrthonormalOutput) {
  // q = 10, K = 3: k0 = 8, S = round(2/3) * 3 = 3, so 7 common dims and 1 per expert.
  const std::vector<Eigen::MatrixXd> t = {random_matrix(10, 12, 8), random_matrix(10, 12, 9), random_matrix(10, 12, 10)};
  SpectrumStats stats;
  const Eigen::MatrixXd out = iso_cts_merge(t, 0.8, &stats);
  EXPECT_EQ(stats.common_dims, 7);
  EXPECT_EQ(stats.singular_values.size(), 10u);
  // out = c U V^T with orthonormal U (10x10) and V (12x10): out out^T = c^2 I.
  const double c = stats.isotropic_value;
  EXPECT_LT((out * out.transpose() - c * c * Eigen::MatrixXd::Identity(10, 10)).norm(), 1e-9);
}

TEST(RoundHalfEven, MatchesPython) {
  EXPECT_EQ(round_half_even(0.5), 0);
  EXPECT_EQ(round_half_even(1.5), 2);
  EXPECT_EQ(round_half_even(2.5), 2);
  EXPECT_EQ(round_half_even(2.4999), 2);
  EXPECT_EQ(round_half_even(2.6), 3);
  EXPECT_EQ(round_half_even(0.0), 0);
}

TEST(Tsv, OneExpertIsReturnedExactly) {
  const Eigen::MatrixXd x = random_matrix(9, 6, 11);
  EXPECT_LT((tsv_merge({x}, nullptr) - x).norm(), 1e-10 * x.norm());
}

TEST(Tsv, SingularValuesAreTheKeptOnesAndOrthogonalTasksSumTheirTruncations) {
  // Two experts on orthogonal row and column blocks: the merge is the sum of their top-k parts.
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(8, 8), b = Eigen::MatrixXd::Zero(8, 8);
  a.topLeftCorner(4, 4) = random_matrix(4, 4, 12);
  b.bottomRightCorner(4, 4) = random_matrix(4, 4, 13);
  SpectrumStats stats;
  const Eigen::MatrixXd out = tsv_merge({a, b}, &stats);
  EXPECT_LT((out - (a + b)).norm(), 1e-10);  // k = 4 = each expert's rank: nothing truncated
  std::vector<double> expected;
  for (const auto& x : {a, b}) {
    const Eigen::VectorXd s = singular_values(x);
    for (int i = 0; i < 4; ++i) expected.push_back(s(i));
  }
  std::sort(expected.begin(), expected.end(), std::greater<>());
  ASSERT_EQ(stats.singular_values.size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_NEAR(stats.singular_values[i], expected[i], 1e-12);
  const Eigen::VectorXd s_out = singular_values(out);
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_NEAR(s_out(static_cast<Eigen::Index>(i)), expected[i], 1e-10);
}

TEST(Tsv, ExpertOrderDoesNotMatter) {
  const std::vector<Eigen::MatrixXd> t = {random_matrix(9, 9, 20), random_matrix(9, 9, 21), random_matrix(9, 9, 22)};
  const Eigen::MatrixXd forward = tsv_merge(t, nullptr);
  const Eigen::MatrixXd backward = tsv_merge({t[2], t[0], t[1]}, nullptr);
  EXPECT_LT((forward - backward).norm(), 1e-9 * forward.norm());
}

TEST(BasisEquivariance, IsoAndTsvCommuteWithOrthogonalChangesOfBasis) {
  // M -> P^T M Q changes the result the same way: these operators are basis-free.
  const std::vector<Eigen::MatrixXd> t = {random_matrix(8, 8, 30), random_matrix(8, 8, 31)};
  const Eigen::MatrixXd p = random_orthogonal(8, 32), q = random_orthogonal(8, 33);
  std::vector<Eigen::MatrixXd> rotated;
  for (const auto& x : t) rotated.push_back(p.transpose() * x * q);
  EXPECT_LT((tsv_merge(rotated, nullptr) - p.transpose() * tsv_merge(t, nullptr) * q).norm(), 1e-9);
  EXPECT_LT((iso_c_merge(rotated, nullptr) - p.transpose() * iso_c_merge(t, nullptr) * q).norm(), 1e-9);
  EXPECT_LT((iso_cts_merge(rotated, 0.8, nullptr) - p.transpose() * iso_cts_merge(t, 0.8, nullptr) * q).norm(), 1e-9);
}

TEST(BasisEquivariance, CoreSpaceTsvIgnoresAGaugeChangeOfTheFactors) {
  std::vector<ExpertFactors> experts = {{random_matrix(20, 3, 1), random_matrix(3, 16, 2)}, {random_matrix(20, 3, 3), random_matrix(3, 16, 4)}};
  auto merged = [](const std::vector<ExpertFactors>& e) {
    const CoreSpace s = build_core_space(e);
    return s.reconstruct_dense(tsv_merge(s.cores, nullptr));
  };
  const Eigen::MatrixXd before = merged(experts);
  for (auto& e : experts) {
    const Eigen::MatrixXd g = random_matrix(3, 3, 9) + 3 * Eigen::MatrixXd::Identity(3, 3);
    e.b = e.b * g;
    e.a = g.inverse() * e.a;
  }
  EXPECT_LT((merged(experts) - before).norm(), 1e-9 * before.norm());
}

}  // namespace
}  // namespace pwmerge::test

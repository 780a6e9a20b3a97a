// model-stock and nuslerp: the reference's hand-worked cases (operators-more.md sections 7 and
// 8, after mergekit's model_stock.py and nuslerp.py), pwmerge's exact cosine where mergekit's
// 1e-6 floor shrinks small LoRA updates, the refused cases naming the module, and Core Space =
// weight space on a bank (both use Frobenius quantities only).
#include "merge/bank_fixture.h"

#include <pwmerge/error.h>
#include <pwmerge/low_rank.h>
#include <pwmerge/model_stock.h>
#include <pwmerge/nuslerp.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

#include <cmath>

namespace pwmerge::test {
namespace {

const Eigen::MatrixXd kTau1 = mat({{1, 0}, {0, 1}}), kTau2 = mat({{1, 1}, {0, 0}});

void expect_near(const Eigen::MatrixXd& got, const Eigen::MatrixXd& expected, double tolerance = 1e-12) {
  ASSERT_EQ(got.rows(), expected.rows());
  EXPECT_LT((got - expected).cwiseAbs().maxCoeff(), tolerance) << got;
}

TEST(ModelStock, ScalesTheMeanByTheInterpolationRatio) {
  Json d;
  expect_near(model_stock_merge({kTau1, kTau2}, "m", &d), mat({{2.0 / 3, 1.0 / 3}, {0, 1.0 / 3}}));
  EXPECT_NEAR(d["mean_cosine"].get<double>(), 0.5, 1e-15);
  EXPECT_NEAR(d["t"].get<double>(), 2.0 / 3, 1e-15);
  expect_near(model_stock_merge({kTau2, kTau2, kTau2}, "m"), kTau2);  // identical updates: the update
  expect_near(model_stock_merge({mat({{1, 0}, {0, 0}}), mat({{0, 0}, {0, 1}})}, "m"), Eigen::MatrixXd::Zero(2, 2));  // orthogonal: 0
  model_stock_merge({kTau1, kTau2, kTau1}, "m", &d);
  EXPECT_NEAR(d["t"].get<double>(), 6.0 / 7, 1e-15);  // c = 2/3
  // Small updates keep their angle: c = 0.5, where mergekit's max(|a||b|, 1e-6) gives 0.01.
  model_stock_merge({1e-4 * kTau1, 1e-4 * kTau2}, "m", &d);
  EXPECT_NEAR(d["mean_cosine"].get<double>(), 0.5, 1e-12);
}

TEST(ModelStock, RefusesWhatIsUndefinedNamingTheModule) {
  try {
    model_stock_merge({kTau1}, "blk.q");
    ADD_FAILURE() << "one expert accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.tensor(), "blk.q");
    EXPECT_EQ(e.category(), ErrorCategory::kUnsupported);
  }
  EXPECT_THROW(model_stock_merge({kTau1, Eigen::MatrixXd::Zero(2, 2)}, "m"), Error);  // a zero update has no direction
  EXPECT_THROW(model_stock_merge({kTau1, -kTau1}, "m"), Error);                       // 1 + (K - 1) c = 0
  MergeOptions o;
  o.method = MergeMethod::kModelStock;
  std::string error;
  EXPECT_FALSE(o.is_valid(1, &error));
  EXPECT_EQ(error, "experts = 1: model-stock needs at least 2");
}

// In Core Space the products come from the cores' factors (two Grams of the stacked factors),
// not from passes over formed cores: the definition on the formed cores to rounding, for
// experts of different ranks, one antiparallel to another (cosine -1); and a zero expert is
// refused the same way.
TEST(ModelStock, FromFactorsEqualsTheDefinitionOnTheFormedCores) {
  std::vector<LowRankUpdate> factors;
  for (int t = 0; t < 5; ++t) {
    const Eigen::Index r = 2 + t % 3;
    factors.push_back({random_matrix(17, r, 40 + 2 * t), random_matrix(r, 13, 41 + 2 * t)});
  }
  factors.push_back({-2.5 * factors[1].b, factors[1].a});
  std::vector<Eigen::MatrixXd> cores;
  for (const auto& f : factors) cores.push_back(f.b * f.a);
  Json by_definition, by_factors;
  const Eigen::MatrixXd expected = model_stock_merge(cores, "m", &by_definition);
  MergeOptions o;
  o.method = MergeMethod::kModelStock;
  const std::vector<double> weights(factors.size(), 1.0);
  const std::vector<std::size_t> experts = {0, 1, 2, 3, 4, 5};
  const std::vector<Eigen::MatrixXd> none;  // cores left as their factors
  const OperatorInput in{none, weights, experts, "m", MergeSpace::kCore, nullptr, &factors};
  const Eigen::MatrixXd got = model_stock_operator(in, o.resolved(), &by_factors);
  EXPECT_LT((got - expected).norm(), 1e-13 * expected.norm());
  EXPECT_NEAR(by_factors["mean_cosine"].get<double>(), by_definition["mean_cosine"].get<double>(), 1e-15);
  EXPECT_NEAR(by_factors["t"].get<double>(), by_definition["t"].get<double>(), 1e-14);
  factors[2].b.setZero();
  try {
    model_stock_operator(in, o.resolved(), nullptr);
    ADD_FAILURE() << "a zero update accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.tensor(), "m");
    EXPECT_NE(std::string(e.what()).find("expert 2"), std::string::npos) << e.what();
  }
}

TEST(NuSlerp, InterpolatesOnTheSphereOfTheRawUpdates) {
  const Eigen::MatrixXd e0 = mat({{1, 0}}), e1 = mat({{0, 1}});
  const double h = std::sqrt(0.5);
  expect_near(nuslerp(e0, e1, 0.5, "m"), mat({{h, h}}));
  expect_near(nuslerp(e0, 2 * e1, 0.5, "m"), mat({{h, 2 * h}}));    // magnitudes are not normalised
  expect_near(nuslerp(e0, 3 * e0, 0.25, "m"), mat({{1.5, 0}}));      // parallel: lerp
  expect_near(nuslerp(e0, -e0, 0.3, "m"), mat({{0.4, 0}}));          // antiparallel in double: lerp
  // (The reference's oracle 4 interpolates full weights, mergekit's `slerp`, which is not offered.)
  // t = 0 and t = 1 return the endpoints.
  const Eigen::MatrixXd a = random_matrix(3, 4, 5), b = random_matrix(3, 4, 6);
  expect_near(nuslerp(a, b, 0.0, "m"), a);
  expect_near(nuslerp(a, b, 1.0, "m"), b);
  EXPECT_THROW(nuslerp(a, Eigen::MatrixXd::Zero(3, 4), 0.5, "m"), Error);
  MergeOptions o;
  o.method = MergeMethod::kNuSlerp;
  std::string error;
  EXPECT_FALSE(o.is_valid(3, &error));
  EXPECT_EQ(error, "experts = 3: nuslerp needs 2");
  EXPECT_TRUE(o.is_valid(2, &error)) << error;
  EXPECT_EQ(*o.resolved().t, 0.5);
}

// Both methods see only Frobenius products and norms, which Core Space keeps exactly.
class FrobeniusMethods : public ::testing::TestWithParam<MergeMethod> {};

TEST_P(FrobeniusMethods, CoreSpaceEqualsWeightSpace) {
  TempDir dir;
  const ExpertBank bank = one_module_bank(dir.path(), 2, 30);
  const BankModule& m = bank.modules().front();
  MergeOptions o;
  o.method = GetParam();
  const ModuleUpdate core = make_static_merge(bank, o)->update(m);
  o.space = MergeSpace::kWeight;
  const ModuleUpdate weight = make_static_merge(bank, o)->update(m);
  const Eigen::MatrixXd from_core = core.low_rank.b * core.low_rank.a;
  EXPECT_LT((from_core - weight.dense).norm(), 1e-12 * weight.dense.norm());
  // And against the definition on the dense updates.
  std::vector<Eigen::MatrixXd> dense;
  for (const auto& entry : m.entries) {
    const ExpertFactors f = bank.load(m, entry);
    dense.push_back(f.b * f.a);
  }
  const Eigen::MatrixXd expected =
      GetParam() == MergeMethod::kModelStock ? model_stock_merge(dense, "blk.q") : nuslerp(dense[0], dense[1], 0.5, "blk.q");
  EXPECT_LT((weight.dense - expected).norm(), 1e-13 * expected.norm());
}

INSTANTIATE_TEST_SUITE_P(Operators, FrobeniusMethods, ::testing::Values(MergeMethod::kModelStock, MergeMethod::kNuSlerp));

}  // namespace
}  // namespace pwmerge::test

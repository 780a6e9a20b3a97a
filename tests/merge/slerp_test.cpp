// slerp: the reference's hand-worked cases (operators-more.md section 8, after mergekit's
// slerp.py: spherical on raw vectors, lerp when |cos| > 0.9995, the full-weight flatten case),
// and through a bank with a base: the update is slerp(W0 + dW_0, W0 + dW_1) - W0 with a module
// that one expert does not adapt interpolated against W0 itself; no base, or three experts,
// are refused.
#include "merge/bank_fixture.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/slerp.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

#include <cmath>

namespace pwmerge::test {
namespace {

void expect_near(const Eigen::MatrixXd& got, const Eigen::MatrixXd& expected, double tolerance = 1e-12) {
  EXPECT_LT((got - expected).cwiseAbs().maxCoeff(), tolerance) << got;
}

TEST(Slerp, InterpolatesRawFullWeightsOnTheSphere) {
  const Eigen::MatrixXd e0 = mat({{1, 0}}), e1 = mat({{0, 1}});
  const double h = std::sqrt(0.5);
  expect_near(slerp(e0, e1, 0.5, "m"), mat({{h, h}}));
  expect_near(slerp(e0, 3 * e0, 0.25, "m"), mat({{1.5, 0}}));  // parallel: lerp
  expect_near(slerp(e0, -e0, 0.3, "m"), mat({{0.4, 0}}));      // antiparallel (|cos| > 0.9995): lerp
  // W0 = I and W1 = [[0,1],[0,1]] as one vector: cos 1/2, theta pi/3, both coefficients 1/sqrt(3).
  expect_near(slerp(mat({{1, 0}, {0, 1}}), mat({{0, 1}, {0, 1}}), 0.5, "m"), mat({{1, 1}, {0, 2}}) / std::sqrt(3.0));
  EXPECT_THROW(slerp(Eigen::MatrixXd::Zero(1, 2), e1, 0.5, "m"), Error);
}

TEST(Slerp, ThroughTheBankTheUpdateIsTheDepartureFromTheBase) {
  TempDir dir;
  BaseSpec base_spec;
  base_spec.weights["blk.q.weight"] = random_matrix(12, 10, 1);
  base_spec.weights["blk.v.weight"] = random_matrix(12, 16, 2);
  base_spec.metadata = tiny_metadata();
  const std::string base_dir = write_base(dir / "base", base_spec);
  const ExpertSpec e1{"e1", lora_config(2, 4, {"q"}), {{"blk.q", {random_matrix(2, 10, 11), random_matrix(12, 2, 12)}}}, tiny_metadata()};
  const ExpertSpec e2{"e2", lora_config(3, 3, {"q", "v"}),
                      {{"blk.q", {random_matrix(3, 10, 13), random_matrix(12, 3, 14)}}, {"blk.v", {random_matrix(3, 16, 15), random_matrix(12, 3, 16)}}},
                      tiny_metadata()};
  std::vector<PeftAdapter> adapters;
  for (const ExpertSpec* e : {&e1, &e2}) adapters.push_back(PeftAdapter::open(write_expert(dir / "experts", *e)));
  const Checkpoint base = Checkpoint::open(base_dir);
  const ExpertBank bank = ExpertBank::build(std::move(adapters), &base);
  MergeOptions o;
  o.method = MergeMethod::kSlerp;
  o.t = 0.3;
  const auto merge = make_static_merge(bank, o, &base);
  auto delta = [](const ExpertSpec& e, const std::string& module) {
    const auto& [a, b] = e.factors.at(module);
    const double scale = e.config["lora_alpha"].get<double>() / e.config["r"].get<double>();
    return Eigen::MatrixXd(scale * b.cast<float>().cast<double>() * a.cast<float>().cast<double>());
  };
  for (const auto& m : bank.modules()) {
    const Eigen::MatrixXd w0 = base_spec.weights.at(m.base_tensor).cast<float>().cast<double>();
    const Eigen::MatrixXd v0 = m.module == "blk.q" ? Eigen::MatrixXd(w0 + delta(e1, m.module)) : w0;  // e1 does not adapt blk.v
    const Eigen::MatrixXd v1 = w0 + delta(e2, m.module);
    const ModuleUpdate u = merge->update(m);
    ASSERT_TRUE(u.is_dense()) << m.module;
    EXPECT_LT((u.dense - (slerp(v0, v1, 0.3, m.module) - w0)).norm(), 1e-10 * u.dense.norm()) << m.module;
  }
  EXPECT_THROW(make_static_merge(bank, o), Error);  // no base
  std::string error;
  EXPECT_FALSE(o.is_valid(3, &error));
  EXPECT_EQ(error, "experts = 3: slerp needs 2");
  EXPECT_EQ(*o.resolved().space, MergeSpace::kWeight);  // its only space is its default
  o.space = MergeSpace::kCore;
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_EQ(error, "space core given with method slerp: slerp runs in weight");
}

}  // namespace
}  // namespace pwmerge::test

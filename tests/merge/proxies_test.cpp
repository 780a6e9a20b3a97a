// Quality proxies (proxies.h) against dense references: each expert's update formed as an m x n
// matrix here, the inner products taken entry by entry.
#include "merge/bank_fixture.h"

#include <pwmerge/operators.h>
#include <pwmerge/proxies.h>
#include <pwmerge/ssr.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

#include <cmath>

namespace pwmerge::test {
namespace {

Eigen::MatrixXd dense_of(const ExpertFactors& f) { return f.b * f.a; }

class Proxies : public ::testing::Test {
 protected:
  TempDir dir_;
};

TEST_F(Proxies, FactorFormulasMatchTheDenseInnerProducts) {
  const ExpertBank bank = one_module_bank(dir_.path(), 3);
  const BankModule& m = bank.modules().front();
  ModuleUpdate merged;  // a random rank-2 update, and the same as a dense matrix
  merged.low_rank.b = random_matrix(12, 2, 7);
  merged.low_rank.a = random_matrix(2, 14, 8);
  const Eigen::MatrixXd d = merged.low_rank.b * merged.low_rank.a;
  ModuleUpdate dense;
  dense.dense = d;
  for (const ModuleUpdate* u : {&merged, &dense}) {
    const ModuleProxies p = module_proxies(bank, m, *u);
    EXPECT_NEAR(p.merged_sq, d.squaredNorm(), 1e-9 * d.squaredNorm());
    for (const auto& e : m.entries) {
      const Eigen::MatrixXd t = dense_of(bank.load(m, e));
      EXPECT_NEAR(p.inner[e.expert], d.cwiseProduct(t).sum(), 1e-9 * d.norm() * t.norm());
      EXPECT_NEAR(p.expert_sq[e.expert], t.squaredNorm(), 1e-9 * t.squaredNorm());
    }
  }
}

// Properties the measures must have on merges whose answer is known.
TEST_F(Proxies, KnownMergesGiveTheirKnownValues) {
  const ExpertBank bank = one_module_bank(dir_.path(), 3);
  const BankModule& m = bank.modules().front();
  auto proxies_of = [&](MergeMethod method, double lambda) {
    MergeOptions o;
    o.method = method;
    const auto merge = make_static_merge(bank, o, nullptr);
    ProxyCollector c(bank);
    c.add(m, merge->update(m));
    return c.to_json(lambda);
  };
  // TA at lambda 1: <sum_s dW_s, dW_t> / ||dW_t||^2 = 1 + sum_{s != t} <dW_s, dW_t> / ||dW_t||^2.
  const Json ta = proxies_of(MergeMethod::kTA, 1.0);
  std::vector<Eigen::MatrixXd> t;
  for (const auto& e : m.entries) t.push_back(dense_of(bank.load(m, e)));
  for (std::size_t i = 0; i < 3; ++i) {
    double cross = 0;
    for (std::size_t s = 0; s < 3; ++s)
      if (s != i) cross += t[s].cwiseProduct(t[i]).sum();
    EXPECT_NEAR(ta["retention"][i].get<double>(), 1 + cross / t[i].squaredNorm(), 1e-9);
  }
  // WA is TA / K: retention a third, cosine unchanged; lambda scales retention, not cosine.
  const Json wa = proxies_of(MergeMethod::kWA, 1.0), wa2 = proxies_of(MergeMethod::kWA, 2.0);
  for (std::size_t i = 0; i < 3; ++i) {
    EXPECT_NEAR(wa["retention"][i].get<double>(), ta["retention"][i].get<double>() / 3, 1e-9);
    EXPECT_NEAR(wa["cosine"][i].get<double>(), ta["cosine"][i].get<double>(), 1e-9);
    EXPECT_NEAR(wa2["retention"][i].get<double>(), 2 * wa["retention"][i].get<double>(), 1e-9);
  }
  EXPECT_NEAR(wa2["relative_norm"].get<double>(), 2 * wa["relative_norm"].get<double>(), 1e-9);
  // Per module and aggregated agree for a one-module bank.
  EXPECT_EQ(ta["modules"][0]["retention"], ta["retention"]);
}

// The output error on raw calibration inputs against (lambda dW - dW_t) X_t^T formed densely;
// expert e2 has no inputs, so its error is null.
TEST_F(Proxies, OutputErrorOnEachExpertsOwnInputs) {
  const ExpertBank bank = one_module_bank(dir_.path(), 3);
  const BankModule& m = bank.modules().front();
  const Eigen::MatrixXd x0 = random_matrix(40, 14, 21), x1 = random_matrix(7, 14, 22);
  const std::string raw = dir_ / "calib.safetensors";
  write_safetensors(raw, {matrix_tensor("calib.blk.q.e0", x0), matrix_tensor("calib.blk.q.e1", x1)});
  const CalibrationFile file = CalibrationFile::open(raw, calibration_schema(bank));
  MergeOptions o;
  o.method = MergeMethod::kTIES;
  const ModuleUpdate merged = make_static_merge(bank, o, nullptr)->update(m);
  ProxyCollector c(bank, &file);
  c.add(m, merged);
  const double lambda = 0.7;
  const Json j = c.to_json(lambda);
  const Eigen::MatrixXd dw = merged.low_rank.b * merged.low_rank.a;
  const Eigen::MatrixXd xs[2] = {x0.cast<float>().cast<double>(), x1.cast<float>().cast<double>()};  // stored as F32
  for (std::size_t t = 0; t < 2; ++t) {
    const ExpertFactors f = bank.load(m, m.entries[t]);
    const Eigen::MatrixXd dwt = f.b * f.a;
    const double expected = ((lambda * dw - dwt) * xs[t].transpose()).norm() / (dwt * xs[t].transpose()).norm();
    EXPECT_NEAR(j["output_error"][t].get<double>(), expected, 1e-9 * expected) << t;
    EXPECT_EQ(j["modules"][0]["output_error"][t], j["output_error"][t]);
  }
  EXPECT_TRUE(j["output_error"][2].is_null());
  // Without inputs there is no output error at all.
  ProxyCollector without(bank);
  without.add(m, merged);
  EXPECT_FALSE(without.to_json(lambda).contains("output_error"));
}

TEST_F(Proxies, IdenticalAndOrthogonalExperts) {
  // Two identical experts: WA is each of them, so retention = cosine = relative norm = 1.
  const Eigen::MatrixXd a = random_matrix(2, 6, 1), b = random_matrix(5, 2, 2);
  const ExpertSpec same_a{"a", lora_config(2, 2, {"q"}), {{"blk.q", {a, b}}}, ""};
  const ExpertSpec same_b{"b", lora_config(2, 2, {"q"}), {{"blk.q", {a, b}}}, ""};
  std::vector<PeftAdapter> experts;
  experts.push_back(PeftAdapter::open(write_expert(dir_ / "same", same_a)));
  experts.push_back(PeftAdapter::open(write_expert(dir_ / "same", same_b)));
  const ExpertBank same = ExpertBank::build(std::move(experts), nullptr);
  MergeOptions o;
  ProxyCollector c(same);
  c.add(same.modules().front(), make_static_merge(same, o, nullptr)->update(same.modules().front()));
  const Json j = c.to_json(1.0);
  for (int i = 0; i < 2; ++i) {
    EXPECT_NEAR(j["retention"][i].get<double>(), 1.0, 1e-12);
    EXPECT_NEAR(j["cosine"][i].get<double>(), 1.0, 1e-12);
  }
  EXPECT_NEAR(j["relative_norm"].get<double>(), 1.0, 1e-12);
  // Orthogonal experts (disjoint rows and columns): TA keeps each exactly (retention 1), and
  // its cosine with each is 1/sqrt(2) for equal norms.
  Eigen::MatrixXd a1 = Eigen::MatrixXd::Zero(1, 6), a2 = a1, b1 = Eigen::MatrixXd::Zero(5, 1), b2 = b1;
  a1(0, 0) = 1;
  b1(0, 0) = 2;
  a2(0, 3) = 2;
  b2(4, 0) = 1;
  const ExpertSpec o1{"o1", lora_config(1, 1, {"q"}), {{"blk.q", {a1, b1}}}, ""}, o2{"o2", lora_config(1, 1, {"q"}), {{"blk.q", {a2, b2}}}, ""};
  std::vector<PeftAdapter> ortho;
  ortho.push_back(PeftAdapter::open(write_expert(dir_ / "ortho", o1)));
  ortho.push_back(PeftAdapter::open(write_expert(dir_ / "ortho", o2)));
  const ExpertBank bank = ExpertBank::build(std::move(ortho), nullptr);
  o.method = MergeMethod::kTA;
  ProxyCollector t(bank);
  t.add(bank.modules().front(), make_static_merge(bank, o, nullptr)->update(bank.modules().front()));
  const Json k = t.to_json(1.0);
  for (int i = 0; i < 2; ++i) {
    EXPECT_NEAR(k["retention"][i].get<double>(), 1.0, 1e-12);
    EXPECT_NEAR(k["cosine"][i].get<double>(), 1 / std::sqrt(2.0), 1e-12);
  }
  EXPECT_NEAR(k["relative_norm"].get<double>(), std::sqrt(2.0), 1e-12);
}

}  // namespace
}  // namespace pwmerge::test

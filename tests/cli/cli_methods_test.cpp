// `pwmerge static --method ties|tsv|iso-cts|iso-c` end to end on the tiny synthetic bank: the
// checkpoint and the adapter re-read and compared with the operator applied here to the
// experts' own factors, `verify` on every output, and a lambda sweep against separate runs.
#include "util/test_util.h"

#include <pwmerge/core_space.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/nonlinear_operators.h>

#include <gtest/gtest.h>

#include <filesystem>
#include <map>
#include <memory>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

class CliMethods : public ::testing::TestWithParam<std::string> {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 5 --out " + bank()), 0);
  }
  static void TearDownTestSuite() { dir_.reset(); }
  static std::string bank() { return *dir_ / "bank"; }
  static std::string base() { return bank() + "/base"; }
  static std::string static_cmd(const std::string& extra, const std::string& out) {
    return "static --base " + base() + " --experts-dir " + bank() + "/experts --out " + out + " " + extra;
  }

  // The merged Core Space update of one module, computed here from the expert files.
  static Eigen::MatrixXd expected_update(const std::string& method, const std::string& module) {
    std::vector<ExpertFactors> factors;
    for (int t = 0; t < 3; ++t) {
      const PeftAdapter e = PeftAdapter::open(bank() + "/experts/expert-0" + std::to_string(t));
      const LoraModule* m = e.find(module);
      factors.push_back({e.config().scale_for(module) * read_matrix(e.weights(), m->b->name), read_matrix(e.weights(), m->a->name)});
    }
    const CoreSpace space = build_core_space(factors);
    const Eigen::MatrixXd merged = method == "ties"      ? ties_merge(space.cores, 0.2, SignMethod::kMass, nullptr)
                                   : method == "tsv"     ? tsv_merge(space.cores, nullptr)
                                   : method == "iso-cts" ? iso_cts_merge(space.cores, 0.8, nullptr)
                                                         : iso_c_merge(space.cores, nullptr);
    return space.reconstruct_dense(merged);
  }

  static std::unique_ptr<TempDir> dir_;
};
std::unique_ptr<TempDir> CliMethods::dir_;

const std::vector<std::string> kModulesChecked = {
    "action_head.model.transformer_blocks.0.attn1.to_k",  // cross-attention, 128 wide in tiny
    "action_head.model.transformer_blocks.3.ff.net.0.proj",
    "action_head.vl_self_attention.transformer_blocks.2.attn1.to_v"};

TEST_P(CliMethods, CheckpointAndAdapterCarryTheOperatorsUpdate) {
  const std::string method = GetParam();
  TempDir out;
  std::string json;
  ASSERT_EQ(run_cli(static_cmd("--method " + method + " --lambda 0.5 --json", out / "ckpt"), &json), 0);
  ASSERT_EQ(run_cli(static_cmd("--method " + method + " --lambda 0.5 --format adapter", out / "adapter")), 0);
  EXPECT_EQ(run_cli("verify --base " + base() + " " + (out / "ckpt")), 0);
  EXPECT_EQ(run_cli("verify --base " + base() + " " + (out / "adapter")), 0) << "adapter outputs record the base too";
  const Checkpoint merged = Checkpoint::open(out / "ckpt");
  const Checkpoint original = Checkpoint::open(base());
  const PeftAdapter adapter = PeftAdapter::open(out / "adapter");
  for (const auto& module : kModulesChecked) {
    const Eigen::MatrixXd dw = 0.5 * expected_update(method, module);
    const auto& w = merged.at(module + ".weight");
    const Eigen::MatrixXd got = read_matrix(merged.shards()[w.shard], module + ".weight");
    const Eigen::MatrixXd w0 = read_matrix(original.shards()[original.at(module + ".weight").shard], module + ".weight");
    // bf16 output: within one rounding step of W0 + dW (relative 2^-8), plus float noise.
    const Eigen::MatrixXd want = w0 + dw;
    EXPECT_LE(((got - want).array().abs() - (want.array().abs() * 0x1p-8 + 1e-6)).maxCoeff(), 0.0) << method << " " << module;
    const LoraModule* m = adapter.find(module);
    ASSERT_NE(m, nullptr);
    const Eigen::MatrixXd applied = read_matrix(adapter.weights(), m->b->name) * read_matrix(adapter.weights(), m->a->name);
    EXPECT_LT((applied - dw).norm(), 1e-5 * dw.norm()) << method << " " << module;
  }
  // Diagnostics users of the method look at.
  const Json summary = parse_json_strict(json, "stdout");
  const Json& first = summary["outputs"]["modules"][0]["diagnostics"];
  if (method == "ties") {
    EXPECT_TRUE(first.contains("sign_conflict_fraction"));
    EXPECT_NEAR(first["kept_fraction_per_expert"].get<double>(), 0.2, 0.01);
  } else {
    EXPECT_FALSE(first["singular_values"].empty());
    EXPECT_EQ(first["energy_fraction_per_expert"].size(), 3u);
  }
}

TEST_P(CliMethods, LambdaSweepGivesTheBytesOfSeparateRuns) {
  const std::string method = GetParam();
  TempDir out;
  ASSERT_EQ(run_cli(static_cmd("--method " + method + " --lambda 0.3,0.8", out / "sweep")), 0);
  ASSERT_EQ(run_cli(static_cmd("--method " + method + " --lambda 0.8", out / "single")), 0);
  EXPECT_EQ(run_cli("verify --base " + base() + " " + (out / "sweep/lambda-0.3")), 0);
  expect_same_output_elsewhere(out / "single", out / "sweep/lambda-0.8");
  EXPECT_EQ(regular_files_below(out / "single").size(), 8u);  // 3 shards, index, config.json, metadata.json, README.md, pwmerge.json
}

std::string method_test_name(const ::testing::TestParamInfo<std::string>& p) {
  return p.param == "iso-cts" ? "IsoCts" : p.param == "iso-c" ? "IsoC" : p.param;
}
INSTANTIATE_TEST_SUITE_P(Methods, CliMethods, ::testing::Values("ties", "tsv", "iso-cts", "iso-c"), method_test_name);

// A weight-space merge stored as an adapter of rank N is a best rank-N approximation of the
// merged update. On this 4-expert bank Eigen 3.4.0's BDCSVD (pwmerge's SVD until 2026-12) read
// outside an index array while truncating the TSV result and wrote NaN factors. The reference
// spectrum is Jacobi's SVD, an independent algorithm.
TEST(CliWeightSpaceAdapter, IsTheTruncatedSvdOfTheWeightSpaceMerge) {
  TempDir dir;
  const std::string bank = dir / "bank";
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 4 --out " + bank), 0);
  const std::vector<std::string> modules = {"action_head.model.transformer_blocks.13.attn1.to_out.0",  // where BDCSVD failed
                                            "action_head.model.transformer_blocks.0.attn1.to_k"};
  std::map<std::string, std::vector<Eigen::MatrixXd>> updates;
  for (int t = 0; t < 4; ++t) {
    const PeftAdapter e = PeftAdapter::open(bank + "/experts/expert-0" + std::to_string(t));
    for (const auto& module : modules) {
      const LoraModule* m = e.find(module);
      updates[module].push_back(e.config().scale_for(module) * read_matrix(e.weights(), m->b->name) * read_matrix(e.weights(), m->a->name));
    }
  }
  constexpr Eigen::Index kRank = 4;
  for (const std::string method : {"tsv", "iso-cts", "iso-c", "ties"}) {
    SCOPED_TRACE(method);
    const std::string out = dir / ("adapter-" + method);
    ASSERT_EQ(run_cli("static --space weight --format adapter --out-rank 4 --lambda 0.5 --method " + method + " --base " + bank +
                      "/base --experts-dir " + bank + "/experts --out " + out),
              0);
    const PeftAdapter adapter = PeftAdapter::open(out);
    for (const auto& module : modules) {
      const std::vector<Eigen::MatrixXd>& t = updates.at(module);
      const Eigen::MatrixXd merged = 0.5 * (method == "tsv"       ? tsv_merge(t, nullptr)
                                            : method == "iso-cts" ? iso_cts_merge(t, 0.8, nullptr)
                                            : method == "iso-c"   ? iso_c_merge(t, nullptr)
                                                                  : ties_merge(t, 0.2, SignMethod::kMass, nullptr));
      const Eigen::JacobiSVD<Eigen::MatrixXd> svd(merged);
      const double optimal_error = svd.singularValues().tail(svd.singularValues().size() - kRank).norm();
      const LoraModule* m = adapter.find(module);
      ASSERT_NE(m, nullptr) << module;
      const Eigen::MatrixXd b = read_matrix(adapter.weights(), m->b->name), a = read_matrix(adapter.weights(), m->a->name);
      EXPECT_EQ(b.cols(), kRank) << module;
      // Eckart-Young: no rank-4 matrix is closer, and the optimum is reached (however close the
      // 4th and 5th singular values are, which TSV's near-isotropic spectra make them).
      EXPECT_NEAR((merged - b * a).norm(), optimal_error, 1e-5 * merged.norm()) << module;
    }
  }
}

TEST(CliMethodFlags, InvalidValuesAreUsageErrorsNamingTheFlag) {
  TempDir dir;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --out " + (dir / "bank")), 0);
  const std::string common = "static --base " + (dir / "bank/base") + " --experts-dir " + (dir / "bank/experts") + " --out " + (dir / "o");
  struct Case {
    std::string args, flag;
  };
  for (const Case& c : std::vector<Case>{{"--method ties --density 0", "--density"},
                                         {"--method ties --density 1.5", "--density"},
                                         {"--method iso-cts --common-fraction 0", "--common-fraction"},
                                         {"--method ties --lambda ''", "--lambda"},
                                         {"--method ties --lambda 1:0:0.1", "--lambda"},
                                         {"--method tsv --weights 1,2", "--weights"},
                                         {"--method ties --sign-method vote", "--sign-method"},
                                         {"--method ties --space dense", "--space"}}) {
    std::string err;
    EXPECT_EQ(run_cli(common + " " + c.args, nullptr, &err), 2) << c.args;
    EXPECT_NE(err.find(c.flag), std::string::npos) << c.args << ": " << err;
    EXPECT_FALSE(fs::exists(dir / "o")) << c.args;
  }
}

TEST(CliMethodFlags, HelpShowsDefaultsAndThePapersLambdas) {
  std::string out;
  EXPECT_EQ(run_cli("static --help", &out), 0);
  for (const char* needle : {"0.8 for ties", "0.3 for tsv", "0.4 for iso-cts", "--density", "0.2", "--common-fraction", "mass"})
    EXPECT_NE(out.find(needle), std::string::npos) << needle;
}

}  // namespace
}  // namespace pwmerge::test

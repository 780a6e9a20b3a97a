// `pwmerge synth --calib`, `pwmerge calib reduce` and `pwmerge static --method ssr` end to end
// on the tiny synthetic bank: outputs verified, the SSR merge reproducing each expert's outputs
// on its own calibration inputs better than WA, TA and TIES (computed here from the raw inputs
// and the written adapters), and bad calibration files refused with nothing written.
#include "util/test_util.h"

#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/formats/sha256.h>

#include <gtest/gtest.h>

#include <filesystem>
#include <limits>
#include <memory>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

constexpr const char* kToK = "action_head.model.transformer_blocks.0.attn1.to_k";  // cross-attention, 128 wide

class CliSsr : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 5 --calib 32 --out " + bank()), 0);
    ASSERT_EQ(run_cli("calib reduce --experts-dir " + experts() + " --raw " + raw() + " --out " + stats()), 0);
  }
  static void TearDownTestSuite() { dir_.reset(); }
  static std::string bank() { return *dir_ / "bank"; }
  static std::string base() { return bank() + "/base"; }
  static std::string experts() { return bank() + "/experts"; }
  static std::string raw() { return bank() + "/calib.safetensors"; }
  static std::string stats() { return *dir_ / "stats.safetensors"; }
  static std::string static_cmd(const std::string& extra, const std::string& out) {
    return "static --base " + base() + " --experts-dir " + experts() + " --out " + out + " " + extra;
  }

  // dW = scale * B A of one module of an adapter folder.
  static Eigen::MatrixXd update_of(const PeftAdapter& a, const std::string& module) {
    const LoraModule* m = a.find(module);
    if (!m) throw std::runtime_error("no module " + module);
    return a.config().scale_for(module) * read_matrix(a.weights(), m->b->name) * read_matrix(a.weights(), m->a->name);
  }

  // sum over modules and experts of ||X_k dW_k^T - X_k dW^T||^2 relative to ||X_k dW_k^T||^2.
  static double relative_output_error(const std::string& merged_adapter) {
    const SafetensorsFile calib = SafetensorsFile::open(raw());
    const PeftAdapter merged = PeftAdapter::open(merged_adapter);
    std::vector<PeftAdapter> originals;
    for (int k = 0; k < 3; ++k) originals.push_back(PeftAdapter::open(experts() + "/expert-0" + std::to_string(k)));
    double error = 0, energy = 0;
    for (const auto& m : merged.modules()) {
      const Eigen::MatrixXd dw = update_of(merged, m.module);
      for (int k = 0; k < 3; ++k) {
        const Eigen::MatrixXd x = read_matrix(calib, "calib." + m.module + ".expert-0" + std::to_string(k));
        const Eigen::MatrixXd target = x * update_of(originals[static_cast<std::size_t>(k)], m.module).transpose();
        error += (target - x * dw.transpose()).squaredNorm();
        energy += target.squaredNorm();
      }
    }
    return std::sqrt(error / energy);
  }

  static std::unique_ptr<TempDir> dir_;
};
std::unique_ptr<TempDir> CliSsr::dir_;

TEST_F(CliSsr, SynthCalibrationIsDeterministicAndShapedLikeTheBank) {
  TempDir t;
  std::string json;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 5 --calib 32 --json --out " + (t / "b"), &json), 0);
  EXPECT_EQ(read_file(t / "b/calib.safetensors"), read_file(raw()));
  EXPECT_EQ(parse_json_strict(json, "stdout")["calib"], t / "b/calib.safetensors");
  const SafetensorsFile calib = SafetensorsFile::open(raw());
  EXPECT_EQ(calib.tensors().size(), 120u * 3u);
  EXPECT_EQ(calib.at(std::string("calib.") + kToK + ".expert-02").shape, (Shape{32, 128}));
  EXPECT_EQ(calib.at("calib.action_head.model.transformer_blocks.3.ff.net.2.expert-00").shape, (Shape{32, 384}));
  EXPECT_EQ(calib.at(std::string("calib.") + kToK + ".expert-00").dtype, Dtype::kBF16) << "the base dtype";
}

TEST_F(CliSsr, ReducedAndRawCalibrationGiveOneMergeThatBeatsWaTaAndTies) {
  TempDir out;
  // Statistics do not depend on the thread count.
  ASSERT_EQ(run_cli("calib reduce --threads 1 --experts-dir " + experts() + " --raw " + raw() + " --out " + (out / "s1.safetensors")), 0);
  EXPECT_EQ(read_file(out / "s1.safetensors"), read_file(stats()));

  std::string json;
  ASSERT_EQ(run_cli(static_cmd("--method ssr --calib " + stats() + " --json --threads 2", out / "ckpt"), &json), 0);
  ASSERT_EQ(run_cli(static_cmd("--method ssr --calib " + stats() + " --format adapter --threads 1", out / "ssr")), 0);
  ASSERT_EQ(run_cli(static_cmd("--method ssr --calib " + raw() + " --format adapter", out / "ssr-raw")), 0);
  EXPECT_EQ(read_file(out / "ssr/adapter_model.safetensors"), read_file(out / "ssr-raw/adapter_model.safetensors"))
      << "raw inputs are reduced to the same statistics";
  EXPECT_EQ(run_cli("verify --base " + base() + " " + (out / "ckpt")), 0);
  EXPECT_EQ(run_cli("verify --base " + base() + " " + (out / "ssr")), 0);

  // The manifest records the method, the ridge and which calibration data.
  const Json manifest = read_json_file(out / "ckpt/pwmerge.json");
  const std::string dump = manifest.dump();
  EXPECT_NE(dump.find("\"method\":\"ssr\""), std::string::npos);
  EXPECT_NE(dump.find("\"ridge\":0.0001"), std::string::npos);
  EXPECT_NE(dump.find(sha256_file(stats())), std::string::npos);
  EXPECT_NE(dump.find("\"kind\":\"stats\""), std::string::npos);

  // The checkpoint carries W0 + dW of the adapter (bf16 rounding).
  const Checkpoint merged = Checkpoint::open(out / "ckpt"), original = Checkpoint::open(base());
  const std::string w = std::string(kToK) + ".weight";
  const Eigen::MatrixXd want = read_matrix(original.shards()[original.at(w).shard], w) + update_of(PeftAdapter::open(out / "ssr"), kToK);
  const Eigen::MatrixXd got = read_matrix(merged.shards()[merged.at(w).shard], w);
  EXPECT_LE(((got - want).array().abs() - (want.array().abs() * 0x1p-8 + 1e-6)).maxCoeff(), 0.0);

  // Each expert's outputs on its own calibration inputs: SSR reproduces them best.
  ASSERT_EQ(run_cli(static_cmd("--method wa --format adapter", out / "wa")), 0);
  ASSERT_EQ(run_cli(static_cmd("--method ta --format adapter", out / "ta")), 0);
  ASSERT_EQ(run_cli(static_cmd("--method ties --format adapter", out / "ties")), 0);
  const double ssr = relative_output_error(out / "ssr"), wa = relative_output_error(out / "wa");
  const double ta = relative_output_error(out / "ta"), ties = relative_output_error(out / "ties");
  RecordProperty("relative_output_error", "ssr " + std::to_string(ssr) + " wa " + std::to_string(wa) + " ta " + std::to_string(ta) +
                                              " ties " + std::to_string(ties));
  EXPECT_LT(ssr, 0.9 * wa);
  EXPECT_LT(ssr, 0.9 * ties);
  EXPECT_LT(ssr, 0.9 * ta);
  // The summary reports the same errors, computed from the statistics alone.
  const Json summary = parse_json_strict(json, "stdout");
  const Json& e = summary["ssr"]["relative_output_error"];
  EXPECT_NEAR(e["ssr"].get<double>(), ssr, 1e-4 * ssr);
  EXPECT_NEAR(e["wa"].get<double>(), wa, 1e-4 * wa);
  EXPECT_NEAR(e["ta"].get<double>(), ta, 1e-4 * ta);
  EXPECT_TRUE(summary["ssr"]["modules_without_tokens"].empty());
  EXPECT_EQ(summary["outputs"]["modules"][0]["diagnostics"]["tokens"], 96);
}

TEST_F(CliSsr, ModulesWithoutCalibrationTokensFallBackToTaskArithmeticAndSaySo) {
  TempDir out;
  const SafetensorsFile calib = SafetensorsFile::open(raw());
  std::vector<NamedTensor> only;
  for (int k = 0; k < 3; ++k) {
    const std::string name = std::string("calib.") + kToK + ".expert-0" + std::to_string(k);
    only.push_back(matrix_tensor(name, read_matrix(calib, name)));
  }
  write_safetensors(out / "one-module.safetensors", only);
  std::string json, err;
  ASSERT_EQ(run_cli(static_cmd("--method ssr --format adapter --json --calib " + (out / "one-module.safetensors"), out / "ssr"), &json, &err), 0);
  const Json summary = parse_json_strict(json, "stdout");
  EXPECT_EQ(summary["ssr"]["modules_without_tokens"].size(), 119u);
  EXPECT_NE(err.find("119 modules had no calibration tokens"), std::string::npos) << err;
  ASSERT_EQ(run_cli(static_cmd("--method ta --format adapter", out / "ta")), 0);
  const PeftAdapter ssr = PeftAdapter::open(out / "ssr"), ta = PeftAdapter::open(out / "ta");
  const std::string other = "action_head.model.transformer_blocks.3.ff.net.2";
  EXPECT_LT((update_of(ssr, other) - update_of(ta, other)).norm(), 1e-6 * update_of(ta, other).norm());
  EXPECT_GT((update_of(ssr, kToK) - update_of(ta, kToK)).norm(), 1e-2 * update_of(ta, kToK).norm());
}

TEST_F(CliSsr, BadCalibrationFilesAreClearErrorsAndWriteNothing) {
  TempDir t;
  const std::string k = std::string("calib.") + kToK + ".expert-0";
  auto three = [&](const Eigen::MatrixXd& x0) {
    return std::vector<NamedTensor>{matrix_tensor(k + "0", x0), matrix_tensor(k + "1", random_matrix(4, 128, 2)),
                                    matrix_tensor(k + "2", random_matrix(4, 128, 3))};
  };
  write_safetensors(t / "width.safetensors", three(random_matrix(4, 7, 1)));
  Eigen::MatrixXd nan = random_matrix(4, 128, 1);
  nan(2, 5) = std::numeric_limits<double>::quiet_NaN();
  write_safetensors(t / "nan.safetensors", three(nan));
  write_safetensors(t / "zero.safetensors", {f32_tensor(k + "0", {0, 128}, {})});
  write_safetensors(t / "unknown.safetensors", {matrix_tensor(k + "9", random_matrix(4, 128, 1))});
  // Statistics of the same experts in another order, and of another bank.
  ASSERT_EQ(run_cli("calib reduce --expert " + experts() + "/expert-02 --expert " + experts() + "/expert-01 --expert " + experts() +
                    "/expert-00 --raw " + raw() + " --out " + (t / "reversed.safetensors")),
            0);
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 6 --calib 4 --out " + (t / "other")), 0);
  ASSERT_EQ(run_cli("calib reduce --experts-dir " + (t / "other/experts") + " --raw " + (t / "other/calib.safetensors") + " --out " +
                    (t / "other.safetensors")),
            0);
  struct Case {
    std::string calib, needle;
  };
  for (const Case& c : std::vector<Case>{{t / "width.safetensors", "expected [tokens, 128]"},
                                         {t / "nan.safetensors", "non-finite value at row 2, column 5"},
                                         {t / "zero.safetensors", "zero tokens"},
                                         {t / "unknown.safetensors", "unexpected tensor name"},
                                         {t / "reversed.safetensors", "'expert-02' in the statistics but 'expert-00' in the bank"},
                                         {t / "other.safetensors", "sha256"},
                                         {t / "missing.safetensors", "missing.safetensors"}}) {
    std::string err;
    EXPECT_NE(run_cli(static_cmd("--method ssr --calib " + c.calib, t / "out"), nullptr, &err), 0) << c.calib;
    EXPECT_NE(err.find(c.needle), std::string::npos) << c.calib << ": " << err;
    EXPECT_FALSE(fs::exists(t / "out")) << c.calib;
    // calib reduce refuses the same raw inputs.
    if (c.calib.find("width") != std::string::npos || c.calib.find("nan") != std::string::npos || c.calib.find("zero") != std::string::npos) {
      err.clear();
      EXPECT_NE(run_cli("calib reduce --experts-dir " + experts() + " --raw " + c.calib + " --out " + (t / "s.safetensors"), nullptr, &err), 0);
      EXPECT_NE(err.find(c.needle), std::string::npos) << err;
      EXPECT_FALSE(fs::exists(t / "s.safetensors")) << c.calib;
    }
  }
}

TEST_F(CliSsr, FlagsAreCheckedBeforeAnyWork) {
  TempDir t;
  struct Case {
    std::string args, needle;
  };
  for (const Case& c : std::vector<Case>{{"--method ssr", "--calib"},
                                         {"--method wa --calib " + stats(), "--calib"},
                                         {"--method wa --ridge 0.1", "--ridge"},
                                         {"--method ssr --ridge 0 --calib " + stats(), "--ridge"},
                                         {"--method ssr --ridge -1 --calib " + stats(), "--ridge"},
                                         {"--method ssr --space weight --calib " + stats(), "--space"},
                                         {"--method ssr --weights 1,1,2 --calib " + stats(), "--weights"}}) {
    std::string err;
    EXPECT_EQ(run_cli(static_cmd(c.args, t / "out"), nullptr, &err), 2) << c.args;
    EXPECT_NE(err.find(c.needle), std::string::npos) << c.args << ": " << err;
    EXPECT_FALSE(fs::exists(t / "out"));
  }
  std::string err;
  EXPECT_EQ(run_cli("calib reduce --experts-dir " + experts() + " --raw " + raw() + " --out " + stats(), nullptr, &err), 2);
  EXPECT_NE(err.find("--force"), std::string::npos) << err;
  EXPECT_NE(run_cli("calib reduce --experts-dir " + experts() + " --raw " + stats() + " --out " + (t / "s.safetensors"), nullptr, &err), 0);
  EXPECT_NE(err.find("already reduced"), std::string::npos) << err;
  EXPECT_EQ(run_cli("calib reduce --experts-dir " + experts() + " --raw " + raw() + " " + raw() + " --out " + (t / "s.safetensors"), nullptr, &err), 2);
  EXPECT_NE(err.find("listed twice"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(t / "s.safetensors"));
  std::string help;
  EXPECT_EQ(run_cli("static --help", &help), 0);
  EXPECT_NE(help.find("ssr"), std::string::npos);
  EXPECT_NE(help.find("0.0001"), std::string::npos) << "the ridge default";
}

}  // namespace
}  // namespace pwmerge::test

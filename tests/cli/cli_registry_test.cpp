// The method registry (pwmerge/methods.h) end to end: every method `pwmerge static` runs, taken
// from the registry rather than a list kept here, compiles the tiny bank to a checkpoint and to
// an adapter that `verify` accepts, with the same bytes on 1 and 2 threads; `pwmerge methods`
// lists exactly the registry; parameter ranges come back as the registry's one message with
// the flag's name. The operators' values are checked against their oracles elsewhere
// (cli_methods_test, static_methods_test).
#include "util/test_util.h"

#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/counter_rng.h>
#include <pwmerge/methods.h>
#include <pwmerge/operators.h>

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <memory>
#include <set>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

class RegistryMethods : public ::testing::TestWithParam<std::string> {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 9 --calib 16 --out " + bank()), 0);
  }
  static void TearDownTestSuite() { dir_.reset(); }
  static std::string bank() { return *dir_ / "bank"; }
  // A parameter without a default for this method is given the parameter's shared default; a
  // method the three-expert bank does not suit (nuslerp) merges the first two experts.
  static std::string merge_cmd(const MethodInfo& m, const std::string& out, const std::string& extra) {
    MergeOptions options;
    options.method = *m.method;
    std::string cmd = "static --method " + m.name + " --out " + out + " " + extra;
    for (const auto& p : m.parameters)
      if (m.default_of(p).is_null() && p != "weights") {
        if (const auto field = numeric_option(p)) options.*field = find_merge_parameter(p)->default_value.get<double>();
        cmd += " " + find_merge_parameter(p)->flag() + " " + find_merge_parameter(p)->default_value.dump();
      }
    cmd += options.is_valid(3, nullptr) ? " --experts-dir " + bank() + "/experts"
                                        : " --expert " + bank() + "/experts/expert-00 --expert " + bank() + "/experts/expert-01";
    if (m.needs_calibration) cmd += " --calib " + bank() + "/calib.safetensors";
    return cmd;
  }
  static std::unique_ptr<TempDir> dir_;
};
std::unique_ptr<TempDir> RegistryMethods::dir_;

TEST_P(RegistryMethods, CompilesVerifiesAndIsIndependentOfTheThreadCount) {
  const MethodInfo& m = *find_merge_method(GetParam());
  const std::string out = *dir_ / m.name;
  for (const std::string format : {"checkpoint", "adapter"}) {
    // slerp needs the base for either format; a dense (weight-space) update needs a rank to be an adapter.
    std::string base = format == "checkpoint" || m.needs_base ? "--base " + bank() + "/base " : "";
    if (format == "adapter" && m.default_of("space") == "weight") base += "--out-rank 4 ";
    for (const char* threads : {"1", "2"}) {
      std::string err;
      ASSERT_EQ(run_cli(merge_cmd(m, out + "-" + format + "-" + threads, base + "--format " + format + " --threads " + threads), nullptr, &err), 0)
          << m.name << " " << format << ": " << err;
    }
    expect_same_tree(out + "-" + format + "-1", out + "-" + format + "-2");
    const Json manifest = read_ordered_json_file(out + "-" + format + "-1/pwmerge.json");
    EXPECT_EQ(manifest["merge"]["method"], m.name);
    if (format == "checkpoint") {
      std::string report;
      EXPECT_EQ(run_cli("verify --base " + bank() + "/base " + out + "-checkpoint-1", &report), 0) << report;
    }
  }
  // Every other space the method runs in, to a checkpoint.
  for (const auto& space : m.spaces) {
    if (space == "core") continue;
    const std::string dest = out + "-" + space;
    for (const char* threads : {"1", "2"}) {
      std::string err;
      ASSERT_EQ(run_cli(merge_cmd(m, dest + "-" + threads, "--base " + bank() + "/base --space " + space + " --threads " + threads), nullptr, &err), 0)
          << m.name << " " << space << ": " << err;
    }
    expect_same_tree(dest + "-1", dest + "-2");
    EXPECT_EQ(read_ordered_json_file(dest + "-1/pwmerge.json")["merge"]["space"], space);
    std::string report;
    EXPECT_EQ(run_cli("verify --base " + bank() + "/base " + dest + "-1", &report), 0) << report;
  }
}

// Random methods: the seed and the generator are in the manifest, another seed gives other
// bytes, the same seed the same bytes run after run, and `verify --recompute` re-runs the draws.
class RandomMethods : public RegistryMethods {};

TEST_P(RandomMethods, AreKeyedByTheRecordedSeed) {
  const MethodInfo& m = *find_merge_method(GetParam());
  const std::string out = *dir_ / (m.name + "-seeded");
  for (const char* run : {"-5a", "-5b", "-6"}) {
    const std::string seed = run[1] == '5' ? "5" : "6";
    ASSERT_EQ(run_cli(merge_cmd(m, out + run, "--base " + bank() + "/base --format adapter --seed " + seed)), 0) << m.name;
  }
  expect_same_tree(out + "-5a", out + "-5b");
  EXPECT_NE(read_file(out + "-5a/adapter_model.safetensors"), read_file(out + "-6/adapter_model.safetensors"));
  const Json manifest = read_ordered_json_file(out + "-5a/pwmerge.json");
  EXPECT_EQ(manifest["merge"]["seed"], 5);
  EXPECT_EQ(manifest["merge"]["rng"], kCounterRngName);
  EXPECT_EQ(manifest["merge"]["rescale"], "inverse");
  // mergekit's rescale: the same masks, other values; recorded, so the recompute re-runs it.
  ASSERT_EQ(run_cli(merge_cmd(m, out + "-l1", "--base " + bank() + "/base --format adapter --seed 5 --rescale l1")), 0) << m.name;
  EXPECT_NE(read_file(out + "-5a/adapter_model.safetensors"), read_file(out + "-l1/adapter_model.safetensors"));
  EXPECT_EQ(read_ordered_json_file(out + "-l1/pwmerge.json")["merge"]["rescale"], "l1");
  std::string report;
  for (const char* run : {"-5a", "-l1"})
    EXPECT_EQ(run_cli("verify --base " + bank() + "/base --recompute --experts-dir " + bank() + "/experts " + out + run, &report), 0) << report;
}

std::string test_name(const ::testing::TestParamInfo<std::string>& p) {
  std::string name;
  for (char c : p.param) name += c == '-' ? '_' : c;
  return name;
}
INSTANTIATE_TEST_SUITE_P(Static, RegistryMethods, ::testing::ValuesIn(merge_method_names("static")), test_name);

std::vector<std::string> random_method_names() {
  std::vector<std::string> names;
  for (const auto& m : merge_methods())
    if (m.random) names.push_back(m.name);
  return names;
}
INSTANTIATE_TEST_SUITE_P(Static, RandomMethods, ::testing::ValuesIn(random_method_names()), test_name);

TEST(Registry, NamesAreUniqueAndEveryStaticMethodIsAnOperator) {
  std::set<std::string> seen;
  for (const auto& m : merge_methods()) {
    EXPECT_TRUE(seen.insert(m.name).second) << m.name;
    EXPECT_FALSE(m.summary.empty() || m.reference.empty() || m.spaces.empty()) << m.name;
    for (const auto& p : m.parameters) EXPECT_NE(find_merge_parameter(p), nullptr) << m.name << " " << p;
    if (m.command == "static") {
      ASSERT_TRUE(parse_method(m.name).has_value()) << m.name;
      EXPECT_EQ(method_name(*parse_method(m.name)), m.name);
      EXPECT_EQ(is_linear(*parse_method(m.name)), m.linear) << m.name;
    }
  }
  EXPECT_EQ(merge_method_names("route"), std::vector<std::string>{"context-guided"});
}

TEST(Registry, RangesGiveOneMessageNamingTheParameter) {
  const ParameterInfo& density = *find_merge_parameter("density");
  EXPECT_EQ(density.range_text(), "(0, 1]");
  EXPECT_EQ(density.check(1.0), "");
  EXPECT_EQ(density.check(1.5), "density = 1.5: must be in (0, 1]");
  EXPECT_EQ(density.check(0.0), "density = 0: must be in (0, 1]");
  EXPECT_EQ(density.check(std::nan("")), "density = nan: must be a finite number in (0, 1]");
  const ParameterInfo& ridge = *find_merge_parameter("ridge");
  EXPECT_EQ(ridge.check(0.0), "ridge = 0: must be > 0");
  EXPECT_EQ(ridge.check(1e-12), "");
  EXPECT_EQ(ridge.flag(), "--ridge");
  EXPECT_EQ(find_merge_parameter("common_fraction")->flag(), "--common-fraction");
  // The library validates with the registry's ranges and speaks its names, not flags.
  MergeOptions options;
  options.method = MergeMethod::kTIES;
  options.density = 1.5;
  std::string error;
  EXPECT_FALSE(options.is_valid(2, &error));
  EXPECT_EQ(error, "density = 1.5: must be in (0, 1]");
}

TEST(Registry, TheCliSpeaksFlagsAndListsExactlyTheRegistry) {
  TempDir dir;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --out " + (dir / "bank")), 0);
  std::string err;
  EXPECT_EQ(run_cli("static --method ties --density 1.5 --base " + (dir / "bank/base") + " --experts-dir " + (dir / "bank/experts") +
                        " --out " + (dir / "o"),
                    nullptr, &err),
            2);
  EXPECT_NE(err.find("--density = 1.5: must be in (0, 1]"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dir / "o"));
  // A flag the method does not take is refused, not ignored; a parameter without a default is asked for.
  const std::string bank_flags = " --experts-dir " + (dir / "bank/experts") + " --format adapter --out " + (dir / "o");
  EXPECT_EQ(run_cli("static --method ties --seed 3" + bank_flags, nullptr, &err), 2);
  EXPECT_NE(err.find("--seed given with method ties: ties takes no seed"), std::string::npos) << err;
  EXPECT_EQ(run_cli("static --method breadcrumbs" + bank_flags, nullptr, &err), 2);
  EXPECT_NE(err.find("--density: breadcrumbs has no default, a value is needed"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dir / "o"));

  std::string out;
  ASSERT_EQ(run_cli("methods --json", &out), 0);
  const InputJson listed = parse_json_strict(out, "methods --json");
  ASSERT_EQ(listed["methods"].size(), merge_methods().size());
  for (std::size_t i = 0; i < merge_methods().size(); ++i) {
    const MethodInfo& m = merge_methods()[i];
    const InputJson& j = listed["methods"][i];
    EXPECT_EQ(j["name"], m.name);
    ASSERT_EQ(j["parameters"].size(), m.parameters.size()) << m.name;
    for (std::size_t k = 0; k < m.parameters.size(); ++k) EXPECT_EQ(j["parameters"][k]["name"], m.parameters[k]);
  }
  const InputJson& ties = listed["methods"][2];
  ASSERT_EQ(ties["name"], "ties");
  EXPECT_EQ(ties["parameters"][2]["flag"], "--density");
  EXPECT_EQ(ties["parameters"][2]["default"], 0.2);
  EXPECT_EQ(ties["parameters"][2]["range"], "(0, 1]");
  // Defaults are per method: dare keeps 70 % by default, breadcrumbs has no default density.
  for (const auto& j : listed["methods"]) {
    const MethodInfo& m = *find_merge_method(j["name"].get<std::string>());
    for (const auto& p : j["parameters"]) EXPECT_EQ(p["default"], m.default_of(p["name"].get<std::string>())) << m.name;
  }
  EXPECT_EQ(find_merge_method("dare")->default_of("density"), 0.7);
  EXPECT_TRUE(find_merge_method("breadcrumbs")->default_of("density").is_null());

  std::string help;
  ASSERT_EQ(run_cli("static --help", &help), 0);
  for (const auto& name : merge_method_names("static")) EXPECT_NE(help.find(name + ": " + find_merge_method(name)->summary), std::string::npos) << name;
}

}  // namespace
}  // namespace pwmerge::test

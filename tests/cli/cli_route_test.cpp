// `pwmerge route` end to end on the tiny synthetic bank and its contexts: the JSON contract,
// the batch summary recomputed here from the per-episode decisions, routing accuracy on the
// task-structured contexts, and the compiled k* = 1 policy equal to the expert folded alone.
#include "util/test_util.h"

#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/context_file.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/peft.h>

#include <gtest/gtest.h>

#include <filesystem>
#include <memory>
#include <sstream>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

constexpr int kExperts = 6, kEpisodes = 60;

class CliRoute : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts " + std::to_string(kExperts) + " --contexts " + std::to_string(kEpisodes) +
                      " --seed 3 --out " + bank()),
              0);
  }
  static void TearDownTestSuite() { dir_.reset(); }
  static std::string bank() { return *dir_ / "bank"; }
  static std::string contexts() { return bank() + "/contexts.safetensors"; }
  static std::string route_cmd(const std::string& extra) { return "route --experts-dir " + bank() + "/experts --context " + contexts() + " " + extra; }
  static Json route_json(const std::string& extra) {
    std::string out, err;
    EXPECT_EQ(run_cli(route_cmd("--json " + extra), &out, &err), 0) << err;
    return parse_json_strict(out, "route --json");
  }
  static std::unique_ptr<TempDir> dir_;
};
std::unique_ptr<TempDir> CliRoute::dir_;

TEST_F(CliRoute, JsonFollowsTheContract) {
  const Json j = route_json("");
  ASSERT_EQ(j["experts"].size(), static_cast<std::size_t>(kExperts));
  EXPECT_EQ(j["experts"][0], "expert-00");
  EXPECT_EQ(j["layers"].size(), 8u);  // transformer_blocks.{0,2,..,14}.attn1.to_k
  for (const auto& layer : j["layers"]) EXPECT_NE(layer.get<std::string>().find("attn1.to_k"), std::string::npos);
  ASSERT_EQ(j["decisions"].size(), static_cast<std::size_t>(kEpisodes));
  for (const auto& d : j["decisions"]) {
    const std::size_t k = d["k"];
    ASSERT_EQ(d["selected"].size(), k);
    ASSERT_EQ(d["weights"].size(), k);
    ASSERT_EQ(d["scores"].size(), static_cast<std::size_t>(kExperts));
    ASSERT_EQ(d["layer_scores"].size(), static_cast<std::size_t>(kExperts));
    ASSERT_EQ(d["layer_scores"][0].size(), 8u);
    // The definitions, re-derived from the reported table: s_t = sum_l e_tl, gamma = s / sum s.
    double selected_total = 0;
    for (const auto& name : d["selected"]) {
      const std::size_t t = std::stoul(name.get<std::string>().substr(7));
      selected_total += d["scores"][t].get<double>();
    }
    double weight_sum = 0;
    for (std::size_t i = 0; i < k; ++i) {
      const std::size_t t = std::stoul(d["selected"][i].get<std::string>().substr(7));
      double s = 0;
      for (const auto& e : d["layer_scores"][t]) s += e.get<double>();
      EXPECT_NEAR(s, d["scores"][t].get<double>(), 1e-12);
      EXPECT_NEAR(d["weights"][i].get<double>(), s / selected_total, 1e-12);
      weight_sum += d["weights"][i].get<double>();
    }
    EXPECT_NEAR(weight_sum, 1.0, 1e-12);
  }
}

TEST_F(CliRoute, SummaryIsRecomputedFromTheDecisionsAndRoutingIsAccurate) {
  const Json j = route_json("");
  const ContextFile file = ContextFile::open(contexts());
  const auto& labels = *file.labels();
  int top1 = 0, recalled = 0, k_sum = 0;
  std::vector<std::vector<int>> confusion(kExperts, std::vector<int>(kExperts, 0));
  for (std::size_t e = 0; e < labels.size(); ++e) {
    const Json& d = j["decisions"][e];
    EXPECT_EQ(d["episode"], e);
    const std::string truth = "expert-0" + std::to_string(labels[e]);
    EXPECT_EQ(d["label"], truth);
    top1 += d["ranking"][0] == truth;
    for (const auto& s : d["selected"]) recalled += s == truth;
    k_sum += d["k"].get<int>();
    ++confusion[static_cast<std::size_t>(labels[e])][std::stoul(d["ranking"][0].get<std::string>().substr(7))];
  }
  const Json& s = j["summary"];
  EXPECT_DOUBLE_EQ(s["top1_accuracy"].get<double>(), top1 / double(kEpisodes));
  EXPECT_DOUBLE_EQ(s["recall"].get<double>(), recalled / double(kEpisodes));
  EXPECT_DOUBLE_EQ(s["mean_k"].get<double>(), k_sum / double(kEpisodes));
  EXPECT_EQ(s["confusion"].get<std::vector<std::vector<int>>>(), confusion);
  int histogram_total = 0;
  for (const auto& c : s["k_histogram"]) histogram_total += c.get<int>();
  EXPECT_EQ(histogram_total, kEpisodes);
  // The contexts come from the experts' task subspaces; sibling distractors make some scenes
  // ambiguous, which the adaptive set absorbs: recall >= top-1, high both.
  std::printf("[ route ] tiny bank, %d experts, %d episodes: top-1 %.3f, recall %.3f, mean k %.3f\n", kExperts, kEpisodes,
              s["top1_accuracy"].get<double>(), s["recall"].get<double>(), s["mean_k"].get<double>());
  EXPECT_GE(s["top1_accuracy"].get<double>(), 0.8);
  EXPECT_GE(s["recall"].get<double>(), s["top1_accuracy"].get<double>());
  EXPECT_LT(s["mean_k"].get<double>(), 1.5);
}

TEST_F(CliRoute, FixedTopKAndJsonLines) {
  const Json top2 = route_json("--select top2");
  for (const auto& d : top2["decisions"]) EXPECT_EQ(d["k"], 2);
  EXPECT_EQ(top2["summary"]["k_histogram"][1], kEpisodes);
  std::string out;
  ASSERT_EQ(run_cli(route_cmd("--jsonl --select top1"), &out), 0);
  std::istringstream lines(out);
  std::string line;
  int episodes = 0;
  Json last;
  while (std::getline(lines, line)) {
    last = parse_json_strict(line, "jsonl");
    if (!last.contains("summary")) {
      EXPECT_EQ(last["episode"], episodes);
      EXPECT_EQ(last["k"], 1);
      ++episodes;
    }
  }
  EXPECT_EQ(episodes, kEpisodes);
  ASSERT_TRUE(last.contains("summary"));
  EXPECT_EQ(last["summary"]["recall"], last["summary"]["top1_accuracy"]);  // k = 1
}

TEST_F(CliRoute, DecisionsDoNotDependOnThreads) {
  std::string one, two;
  ASSERT_EQ(run_cli(route_cmd("--jsonl --threads 1"), &one), 0);
  ASSERT_EQ(run_cli(route_cmd("--jsonl --threads 2"), &two), 0);
  EXPECT_EQ(one, two);
  // One episode: its decision's products are shared by the threads instead.
  ASSERT_EQ(run_cli(route_cmd("--jsonl --episode 3 --threads 1"), &one), 0);
  ASSERT_EQ(run_cli(route_cmd("--jsonl --episode 3 --threads 2"), &two), 0);
  EXPECT_EQ(one, two);
}

// --score-precision bf16: recorded, and each score within bf16 rounding of the f32 one (the
// scores' exact values are RouterBands' test); refused with the reason on a CPU without it.
TEST_F(CliRoute, Bf16ScoresAreRecordedAndCloseToF32) {
  std::string out, err;
  const int code = run_cli(route_cmd("--json --score-precision bf16"), &out, &err);
  if (code == 2 && err.find("AVX512-BF16") != std::string::npos) GTEST_SKIP() << "this CPU has no AVX512-BF16: " << err;
  ASSERT_EQ(code, 0) << err;
  const Json bf16 = parse_json_strict(out, "route --json"), f32 = route_json("");
  EXPECT_EQ(bf16["router"]["score_precision"], "bf16");
  EXPECT_FALSE(f32["router"].contains("score_precision"));
  ASSERT_EQ(bf16["decisions"].size(), f32["decisions"].size());
  for (std::size_t e = 0; e < f32["decisions"].size(); ++e)
    for (std::size_t t = 0; t < f32["decisions"][e]["scores"].size(); ++t) {
      const double want = f32["decisions"][e]["scores"][t].get<double>();
      EXPECT_NEAR(bf16["decisions"][e]["scores"][t].get<double>(), want, 2e-2 * want) << e << "," << t;
    }
}

TEST_F(CliRoute, KOneCheckpointEqualsTheExpertFoldedAlone) {
  // Find an episode routed to a single expert.
  const Json j = route_json("");
  std::size_t episode = 0;
  while (episode < j["decisions"].size() && j["decisions"][episode]["k"] != 1) ++episode;
  ASSERT_LT(episode, j["decisions"].size());
  const std::string expert = j["decisions"][episode]["selected"][0];
  TempDir out;
  std::string err;
  ASSERT_EQ(run_cli(route_cmd("--base " + bank() + "/base --episode " + std::to_string(episode) + " --out " + (out / "routed")), nullptr, &err), 0)
      << err;
  ASSERT_EQ(run_cli("static --method ta --base " + bank() + "/base --expert " + bank() + "/experts/" + expert + " --out " + (out / "alone")), 0);
  EXPECT_EQ(run_cli("verify --base " + bank() + "/base " + (out / "routed")), 0);
  const Checkpoint routed = Checkpoint::open(out / "routed");
  ASSERT_FALSE(routed.shards().empty());
  for (const auto& shard : routed.shards()) {
    const std::string name = fs::path(shard.path()).filename().string();
    EXPECT_EQ(read_file(out / ("routed/" + name)), read_file(out / ("alone/" + name))) << name;
  }
  // The manifest records the decision.
  const Json manifest = read_json_file(out / "routed/pwmerge.json");
  EXPECT_EQ(manifest["merge"]["method"], "context-guided");
  EXPECT_NE(manifest.dump().find(expert), std::string::npos);
}

TEST_F(CliRoute, RoutedAdapterHoldsTheSelectedExpertsWeightedUpdate) {
  // The first episode routed to two experts (else top2), compiled as an adapter: each module's
  // update is gamma_1 dW_1 + gamma_2 dW_2 at rank 16, computed here from the expert files.
  Json j = route_json("");
  std::size_t episode = 0;
  while (episode < j["decisions"].size() && j["decisions"][episode]["k"] != 2) ++episode;
  std::string select = "";
  if (episode == j["decisions"].size()) {
    episode = 0;
    select = " --select top2";
    j = route_json(select);
  }
  const Json& d = j["decisions"][episode];
  TempDir out;
  std::string err;
  ASSERT_EQ(run_cli(route_cmd("--format adapter --base " + bank() + "/base --episode " + std::to_string(episode) + select + " --out " + (out / "adapter")),
                    nullptr, &err),
            0)
      << err;
  EXPECT_EQ(run_cli("verify --base " + bank() + "/base " + (out / "adapter")), 0);
  const PeftAdapter adapter = PeftAdapter::open(out / "adapter");
  ASSERT_EQ(adapter.modules().size(), 120u);
  for (const char* module : {"action_head.model.transformer_blocks.0.attn1.to_k", "action_head.model.transformer_blocks.7.ff.net.2"}) {
    Eigen::MatrixXd expected;
    for (std::size_t i = 0; i < 2; ++i) {
      const PeftAdapter e = PeftAdapter::open(bank() + "/experts/" + d["selected"][i].get<std::string>());
      const LoraModule* m = e.find(module);
      const Eigen::MatrixXd dw = d["weights"][i].get<double>() * e.config().scale_for(module) * read_matrix(e.weights(), m->b->name) *
                                 read_matrix(e.weights(), m->a->name);
      expected = i == 0 ? dw : Eigen::MatrixXd(expected + dw);
    }
    const LoraModule* m = adapter.find(module);
    ASSERT_NE(m, nullptr) << module;
    EXPECT_EQ(m->rank(), 16u);
    const Eigen::MatrixXd got = adapter.config().scale_for(module) * read_matrix(adapter.weights(), m->b->name) *
                                read_matrix(adapter.weights(), m->a->name);
    EXPECT_LT((got - expected).norm(), 1e-6 * expected.norm()) << module;
  }
}

TEST_F(CliRoute, MisuseIsAUsageErrorAndWritesNothing) {
  TempDir out;
  std::string err;
  EXPECT_EQ(run_cli(route_cmd("--base " + bank() + "/base --out " + (out / "x")), nullptr, &err), 2) << "a batch needs --episode";
  EXPECT_NE(err.find("--episode"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(out / "x"));
  EXPECT_EQ(run_cli(route_cmd("--select top0"), nullptr, &err), 2);
  EXPECT_NE(err.find("--select"), std::string::npos) << err;
  EXPECT_EQ(run_cli(route_cmd("--select top=7"), nullptr, &err), 2) << "k above the number of experts";
  EXPECT_EQ(run_cli(route_cmd("--layers 'nothing'"), nullptr, &err), 2);
  EXPECT_EQ(run_cli(route_cmd("--episode 60"), nullptr, &err), 2);
  EXPECT_NE(err.find("episode 60"), std::string::npos) << err;
  EXPECT_EQ(run_cli(route_cmd("--json --jsonl"), nullptr, &err), 2);
  // A context of the wrong width is a data error naming the layer.
  write_safetensors(out / "narrow.safetensors", {f32_tensor("context", {2, 3}, std::vector<float>(6, 1.0f))});
  EXPECT_EQ(run_cli("route --experts-dir " + bank() + "/experts --context " + (out / "narrow.safetensors"), nullptr, &err), 1);
  EXPECT_NE(err.find("attn1.to_k"), std::string::npos) << err;
  EXPECT_NE(err.find("width 3"), std::string::npos) << err;
}

}  // namespace
}  // namespace pwmerge::test

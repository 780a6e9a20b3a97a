// pwmerge run: a recipe's grid against the same merges run with `pwmerge static` flags (byte
// identity), its names and shards, --plan's refusals (nothing written), resumed runs, and each
// parse refusal naming the recipe line and key.
#include "util/test_util.h"

#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/safetensors.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <map>
#include <memory>
#include <set>
#include <thread>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

class RunRecipe : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 5 --calib 16 --out " + bank()), 0);
  }
  static void TearDownTestSuite() { dir_.reset(); }
  static std::string bank() { return *dir_ / "bank"; }

  void SetUp() override { work_ = std::make_unique<TempDir>(); }
  std::string path(const std::string& rel) const { return *work_ / rel; }
  // A recipe in the work folder over the tiny bank; `merges` is the YAML list of merge entries.
  std::string recipe(const std::string& merges, const std::string& output = "{dir: out}", const std::string& extra = "") const {
    const std::string file = path("recipe.yaml");
    write_file(file, "base: " + bank() + "/base\nexperts_dir: " + bank() + "/experts\ncalibration: " + bank() +
                         "/calib.safetensors\n" + extra + "output: " + output + "\nmerges:\n" + merges);
    return file;
  }
  // The error text of a refused run, which must exit 1 or 2 and leave `out` unwritten.
  std::string refusal(const std::string& args, const std::string& out = "out") const {
    std::string err;
    const int rc = run_cli(args, nullptr, &err);
    EXPECT_TRUE(rc == 1 || rc == 2) << rc << " " << err;
    EXPECT_FALSE(fs::exists(path(out))) << err;
    return err;
  }

  // The unit folders a run wrote under `dir` (its results/ and report files aside).
  std::set<std::string> units_in(const std::string& dir) const {
    std::set<std::string> units;
    if (fs::exists(path(dir)))
      for (const auto& e : fs::directory_iterator(path(dir)))
        if (e.is_directory() && e.path().filename() != "results") units.insert(e.path().filename().string());
    return units;
  }

  static std::unique_ptr<TempDir> dir_;
  std::unique_ptr<TempDir> work_;
};
std::unique_ptr<TempDir> RunRecipe::dir_;

TEST_F(RunRecipe, AGridGivesTheBytesOfTheSameStaticMerges) {
  const std::string file = recipe(
      "  - {method: ties, lambda: [0.6, 1.0], density: [0.1, 0.3]}\n"
      "  - {method: tsv, lambda: 0.3}\n"
      "  - {method: ssr}\n");
  std::string out, err;
  ASSERT_EQ(run_cli("run " + file, &out, &err), 0) << err;
  // Names: the method, each parameter the entry sets (registry order), a single lambda in the
  // name and several as lambda-<value> subfolders.
  EXPECT_EQ(units_in("out"), (std::set<std::string>{"ties-density-0.1", "ties-density-0.3", "tsv-lambda-0.3", "ssr"}));
  for (const char* report : {"report.json", "report.csv", "report.html", "results/ssr.json"}) EXPECT_TRUE(fs::exists(path("out/") + report)) << report;
  // The static merges written where the recipe wrote its units (each manifest's recipe point
  // holds paths relative to its own folder).
  fs::rename(path("out"), path("recipe-out"));
  fs::create_directories(path("out"));
  const std::string experts = " --base " + bank() + "/base --experts-dir " + bank() + "/experts";
  ASSERT_EQ(run_cli("static --method ties --density 0.3 --lambda 0.6,1.0 --out " + path("out/ties-density-0.3") + experts), 0);
  ASSERT_EQ(run_cli("static --method tsv --lambda 0.3 --out " + path("out/tsv-lambda-0.3") + experts), 0);
  ASSERT_EQ(run_cli("static --method ssr --calib " + bank() + "/calib.safetensors --out " + path("out/ssr") + experts), 0);
  for (const char* unit : {"ties-density-0.3", "tsv-lambda-0.3", "ssr"}) expect_same_tree(path("recipe-out/") + unit, path("out/") + unit);
  EXPECT_TRUE(fs::exists(path("recipe-out/ties-density-0.1/lambda-0.6/pwmerge.json")));
  std::string report;
  EXPECT_EQ(run_cli("verify --base " + bank() + "/base " + path("recipe-out/ties-density-0.1/lambda-1"), &report), 0) << report;
}

TEST_F(RunRecipe, ExpertsWithNamesWeightsAndAdapterOutput) {
  const std::string file = path("named.yaml");
  write_file(file, "experts:\n  - {name: first, path: " + bank() + "/experts/expert-00, weight: 2}\n  - " + bank() +
                       "/experts/expert-01\noutput: {dir: out, format: adapter}\nmerges:\n  - {method: wa}\n");
  std::string err;
  ASSERT_EQ(run_cli("run " + file, nullptr, &err), 0) << err;
  fs::rename(path("out"), path("recipe-out"));
  fs::create_directories(path("out"));
  ASSERT_EQ(run_cli("static --method wa --weights 2,1 --format adapter --expert first=" + bank() + "/experts/expert-00 --expert " + bank() +
                        "/experts/expert-01 --out " + path("out/wa")),
            0);
  expect_same_tree(path("recipe-out/wa"), path("out/wa"));
  fs::remove_all(path("out"));
  // A weight where the method takes none is refused rather than dropped.
  write_file(file, "experts:\n  - {path: " + bank() + "/experts/expert-00, weight: 2}\n  - " + bank() +
                       "/experts/expert-01\noutput: {dir: out2, format: adapter}\nmerges:\n  - {method: tsv}\n");
  EXPECT_NE(refusal("run " + file, "out2").find("tsv takes no expert weights"), std::string::npos);
}

// run --hash-cache: the units after the first take the inputs' digests from the cache.
TEST_F(RunRecipe, AHashCacheSparesTheLaterUnitsTheirInputReads) {
  std::this_thread::sleep_for(std::chrono::milliseconds(2100));  // the bank older than the cache's settle time
  std::string err;
  ASSERT_EQ(run_cli("run --threads 1 --hash-cache " + path("digests") + " " + recipe("  - {method: wa}\n  - {method: ta}\n", "{dir: out, format: adapter}"),
                    nullptr, &err),
            0)
      << err;
  std::size_t cached_units = 0;
  for (const std::string unit : {"wa", "ta"}) {
    const Json m = read_ordered_json_file(path("out/" + unit + "/pwmerge.json"));
    if (!m["inputs"].contains("digests_from_cache")) continue;
    ++cached_units;
    std::size_t inputs = m["inputs"]["base"]["files"].size();
    for (const auto& e : m["inputs"]["experts"]) inputs += e["files"].size();
    EXPECT_EQ(m["inputs"]["digests_from_cache"].size(), inputs) << unit;
  }
  EXPECT_EQ(cached_units, 1u) << "the first unit reads every input, the second none";
}

TEST_F(RunRecipe, ShardsRunEveryUnitOnceWithTheUnshardedBytes) {
  const std::string merges = "  - {method: ties, density: [0.1, 0.2, 0.3]}\n  - {method: wa}\n  - {method: iso-c}\n";
  ASSERT_EQ(run_cli("run " + recipe(merges, "{dir: whole, format: adapter}")), 0);
  for (const std::size_t n : {2u, 3u}) {
    const std::string dir = "sharded-" + std::to_string(n);
    const std::string file = recipe(merges, "{dir: " + dir + ", format: adapter}");
    std::multiset<std::string> seen;
    for (std::size_t i = 0; i < n; ++i) {
      const std::set<std::string> before = units_in(dir);
      std::string err;
      ASSERT_EQ(run_cli("run " + file + " --shard " + std::to_string(i) + "/" + std::to_string(n), nullptr, &err), 0) << err;
      for (const auto& u : units_in(dir))
        if (!before.count(u)) seen.insert(u);
    }
    EXPECT_EQ(seen.size(), 5u);  // each unit exactly once
    EXPECT_EQ(std::set<std::string>(seen.begin(), seen.end()).size(), 5u);
    ASSERT_EQ(units_in(dir), units_in("whole"));
    for (const auto& u : units_in("whole")) expect_same_tree(path("whole/" + u), path(dir + "/" + u));
    // The last shard's report gathers every shard's results.
    const InputJson report = read_json_file(path(dir + "/report.json"));
    EXPECT_EQ(report["rows"].size(), 5u);
  }
  // Unit i goes to shard i mod N: shard 1 of 2 holds units 1 and 3.
  const std::string file = recipe(merges, "{dir: one-shard, format: adapter}");
  ASSERT_EQ(run_cli("run " + file + " --shard 1/2"), 0);
  EXPECT_EQ(units_in("one-shard"), (std::set<std::string>{"ties-density-0.2", "wa"}));
  for (const char* bad : {"2/2", "1", "a/2", "0/0"}) EXPECT_NE(refusal("run " + file + " --shard " + bad).find("--shard"), std::string::npos);
}

TEST_F(RunRecipe, AResumedRunSkipsCompleteUnitsAndRedoesDamagedOnes) {
  const std::string file = recipe("  - {method: wa}\n  - {method: ta, lambda: [0.5, 1]}\n", "{dir: out, format: adapter}");
  ASSERT_EQ(run_cli("run " + file), 0);
  const auto wa_bytes = read_file(path("out/wa/adapter_model.safetensors"));
  std::string out;
  ASSERT_EQ(run_cli("run " + file, &out), 0);
  EXPECT_NE(out.find("ran 0 units (2 already complete)"), std::string::npos) << out;
  // A damaged output is not complete; without --force it is refused, with --force redone.
  write_file(path("out/wa/adapter_model.safetensors"), std::string("damaged"));
  std::string err;
  EXPECT_NE(run_cli("run " + file, nullptr, &err), 0);
  EXPECT_NE(err.find("does not hold this merge complete"), std::string::npos) << err;
  ASSERT_EQ(run_cli("run " + file + " --force", &out), 0);
  EXPECT_NE(out.find("ran 1 units (1 already complete)"), std::string::npos) << out;
  EXPECT_EQ(read_file(path("out/wa/adapter_model.safetensors")), wa_bytes);
}

TEST_F(RunRecipe, AnOutputsRecordedPointMergesAgainToTheSameBytes) {
  ASSERT_EQ(run_cli("run " + recipe("  - {method: ties, lambda: [0.6, 1], density: 0.1}\n  - {method: dare, seed: 3}\n")), 0);
  // The point: a one-merge recipe, every parameter resolved, paths relative to the output.
  const fs::path unit = path("out/ties-density-0.1/lambda-0.6");
  const Json point = read_ordered_json_file((unit / "pwmerge.json").string())["recipe"];
  EXPECT_TRUE(fs::equivalent(unit / point["base"].get<std::string>(), bank() + "/base")) << point.dump();
  ASSERT_EQ(point["experts"].size(), 3u);
  EXPECT_EQ(point["experts"][0]["name"], "expert-00");
  EXPECT_TRUE(fs::equivalent(unit / point["experts"][2]["path"].get<std::string>(), bank() + "/experts/expert-02"));
  EXPECT_EQ(point["merges"][0], Json({{"method", "ties"}, {"space", "core"}, {"density", 0.1}, {"sign_method", "mass"}, {"lambda", 0.6}}));
  EXPECT_EQ(point["output"], Json({{"format", "checkpoint"}, {"dtype", "base"}}));
  for (const char* folder : {"out/ties-density-0.1/lambda-0.6", "out/ties-density-0.1/lambda-1", "out/dare-seed-3"}) {
    std::string out, err;
    EXPECT_EQ(run_cli("run " + path(folder) + "/pwmerge.json", &out, &err), 0) << folder << ": " << err;
    EXPECT_NE(out.find("every file identical"), std::string::npos) << out;
  }
  // One byte changed in a merged shard: exit 3, naming the file.
  const std::string shard = path("out/dare-seed-3/model-00001-of-00003.safetensors");
  ASSERT_TRUE(fs::exists(shard));
  std::vector<std::byte> bytes = read_file(shard);
  bytes[bytes.size() - 3] ^= std::byte{1};
  write_file(shard, bytes);
  std::string err;
  EXPECT_EQ(run_cli("run " + path("out/dare-seed-3/pwmerge.json"), nullptr, &err), 3);
  EXPECT_NE(err.find("differs from the output in model-00001-of-00003.safetensors"), std::string::npos) << err;
  // A static output records its point too.
  ASSERT_EQ(run_cli("static --method tsv --format adapter --experts-dir " + bank() + "/experts --out " + path("adapter")), 0);
  EXPECT_EQ(run_cli("run " + path("adapter/pwmerge.json"), nullptr, &err), 0) << err;
}

TEST_F(RunRecipe, ProxiesHookAndReport) {
  // The hook gets its output folder and result path; it scores the number of files in the
  // output, logs the path, and fails for ties outputs.
  const std::string hook = path("hook.sh");
  write_file(hook,
             "echo \"evaluating $1\" >&2\n"
             "case \"$1\" in *ties*) exit 4;; esac\n"
             "printf '{\"files\": %s, \"label\": \"x\"}' \"$(ls \"$1\" | wc -l)\" > \"$2\"\n");
  const std::string file =
      recipe("  - {method: wa}\n  - {method: ta, lambda: [0.5, 1]}\n  - {method: ties}\n", "{dir: out, format: adapter}",
             "evaluate: {proxies: true, command: \"sh '" + hook + "' {output} {result}\", timeout_s: 60}\n");
  std::string out, err;
  EXPECT_EQ(run_cli("run " + file, &out, &err), 1) << err;  // a failed hook fails the run, after every unit
  EXPECT_NE(err.find("ties: the hook exited with status 4"), std::string::npos) << err;
  const InputJson report = read_json_file(path("out/report.json"));
  ASSERT_EQ(report["rows"].size(), 4u);
  std::map<std::string, InputJson> row;
  for (const auto& r : report["rows"]) row[r["folder"].get<std::string>()] = r;
  // Proxies: WA is TA / 3, and lambda scales retention.
  for (std::size_t t = 0; t < 3; ++t) {
    const double ta1 = row["ta/lambda-1"]["retention"][t].get<double>();
    EXPECT_NEAR(row["wa"]["retention"][t].get<double>(), ta1 / 3, 1e-9);
    EXPECT_NEAR(row["ta/lambda-0.5"]["retention"][t].get<double>(), ta1 / 2, 1e-9);
  }
  // The recipe's raw calibration inputs give each expert's output error on its own inputs.
  ASSERT_EQ(row["wa"]["output_error"].size(), 3u);
  for (const auto& e : row["wa"]["output_error"]) EXPECT_GT(e.get<double>(), 0.0);
  // Hook scores: the number of files the adapter output holds (config, weights, manifest, metadata).
  const auto files = regular_files_below(path("out/wa"));
  std::size_t top_level = 0;
  for (const auto& f : files) top_level += f.find('/') == std::string::npos ? 1 : 0;
  EXPECT_EQ(row["wa"]["scores"]["files"].get<double>(), static_cast<double>(top_level + 1));  // + experiment_cfg/
  EXPECT_FALSE(row["wa"]["scores"].contains("label")) << "only numbers join the report";
  EXPECT_EQ(row["wa"]["status"], "ok");
  EXPECT_EQ(row["ties"]["status"], "failed");
  // The method's diagnostics, averaged over the modules its manifest lists them for.
  const InputJson ties_manifest = read_json_file(path("out/ties/pwmerge.json"));
  double kept = 0;
  for (const auto& m : ties_manifest["modules"]) kept += m["diagnostics"]["kept_fraction_per_expert"].get<double>();
  kept /= static_cast<double>(ties_manifest["modules"].size());
  EXPECT_NEAR(row["ties"]["diagnostics"]["kept_fraction_per_expert"].get<double>(), kept, 1e-12);
  EXPECT_NEAR(kept, 0.2, 0.01);  // ties' default density
  EXPECT_TRUE(row["wa"]["diagnostics"].empty());
  EXPECT_NE(row["ties"]["problem"].get<std::string>().find("status 4"), std::string::npos);
  const std::string log = read_text(path("out/results/ta_lambda-0.5.hook.log"));
  EXPECT_NE(log.find("evaluating " + path("out/ta/lambda-0.5")), std::string::npos) << log;
  // The report: the CSV has a row per output and the score column; the page a table row per output.
  const std::string csv = read_text(path("out/report.csv"));
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 5);
  EXPECT_NE(csv.find(",score.files,diagnostic."), std::string::npos) << csv;
  const std::string html = read_text(path("out/report.html"));
  EXPECT_EQ(count_of(html, "<tr class=\"point\">"), 4u);
  for (const char* part : {"id=\"heatmap\"", "class=\"chart curve\"", "id=\"time-bars\"", "id=\"memory-bars\""})
    EXPECT_NE(html.find(part), std::string::npos) << part;
  EXPECT_EQ(count_of(html, "http"), count_of(html, "http://www.w3.org/2000/svg")) << "nothing fetched: the only URL is the SVG namespace";
  EXPECT_EQ(count_of(html, "<script src"), 0u);
  // pwmerge report gathers the same rows again.
  fs::remove(path("out/report.json"));
  ASSERT_EQ(run_cli("report " + path("out"), &out), 0);
  EXPECT_EQ(read_json_file(path("out/report.json")), report);
}

TEST_F(RunRecipe, OverridesMergeTheirModulesWithTheirOwnParameters) {
  // ties at density 0.2, but 0.5 on the key projections: each module's factors must be those of
  // the separate run that used its density.
  const std::string file = recipe(
      "  - method: ties\n"
      "    density: 0.2\n"
      "    overrides:\n"
      "      - {modules: '.*\\.to_k', density: 0.5}\n",
      "{dir: out, format: adapter}");
  std::string err;
  ASSERT_EQ(run_cli("run " + file, nullptr, &err), 0) << err;
  const std::string experts = " --format adapter --experts-dir " + bank() + "/experts --out ";
  ASSERT_EQ(run_cli("static --method ties --density 0.2" + experts + path("d02")), 0);
  ASSERT_EQ(run_cli("static --method ties --density 0.5" + experts + path("d05")), 0);
  const SafetensorsFile merged = SafetensorsFile::open(path("out/ties-density-0.2/adapter_model.safetensors"));
  const SafetensorsFile low = SafetensorsFile::open(path("d02/adapter_model.safetensors")), high = SafetensorsFile::open(path("d05/adapter_model.safetensors"));
  std::size_t overridden = 0, others = 0;
  for (const auto& t : merged.tensors()) {
    const bool key_projection = t.name.find(".to_k.") != std::string::npos;
    const Eigen::MatrixXd expected = read_matrix(key_projection ? high : low, t.name);
    EXPECT_TRUE(read_matrix(merged, t.name) == expected) << t.name;
    (key_projection ? overridden : others) += 1;
  }
  EXPECT_GT(overridden, 0u);
  EXPECT_GT(others, 0u);
  // The manifest records the override on the merge and on each module it applied to.
  const InputJson m = read_json_file(path("out/ties-density-0.2/pwmerge.json"));
  EXPECT_EQ(m["merge"]["overrides"], InputJson::parse(R"([{"modules": ".*\\.to_k", "density": 0.5}])"));
  for (const auto& module : m["modules"]) {
    const bool key_projection = module["module"].get<std::string>().ends_with(".to_k");
    EXPECT_EQ(module["diagnostics"].contains("override"), key_projection) << module.dump();
  }
  // Its recorded point carries the overrides, so it merges again to the same bytes.
  EXPECT_EQ(run_cli("run " + path("out/ties-density-0.2/pwmerge.json"), nullptr, &err), 0) << err;
  // Refusals: a list value, an unknown key, a bad pattern, a method without overrides.
  EXPECT_NE(refusal("run " + recipe("  - {method: ties, overrides: [{modules: x, density: [0.1]}]}\n"), "out-refused").find("one value, not a list"),
            std::string::npos);
  EXPECT_NE(refusal("run " + recipe("  - {method: ties, overrides: [{modules: x, gamma: 0.1}]}\n"), "out-refused").find("key 'gamma'"),
            std::string::npos);
  EXPECT_NE(refusal("run " + recipe("  - {method: ties, overrides: [{modules: '(?<=a)b', density: 0.1}]}\n"), "out-refused").find("modules"),
            std::string::npos);
  EXPECT_NE(refusal("run " + recipe("  - {method: ssr, overrides: [{modules: x, ridge: 0.1}]}\n"), "out-refused").find("no per-module overrides"),
            std::string::npos);
}

TEST_F(RunRecipe, RouteEntriesMergeAnEpisodesDecisionAsRouteDoes) {
  TempDir routed_bank;
  const std::string rb = routed_bank / "bank";
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 3 --seed 6 --contexts 6 --out " + rb), 0);
  const std::string file = path("route.yaml");
  write_file(file, "base: " + rb + "/base\nexperts_dir: " + rb + "/experts\ncontexts: " + rb + "/contexts.safetensors\noutput: {dir: out}\n"
                   "merges:\n  - {method: route, select: [adaptive, top2], episode: [1, 4]}\n");
  std::string err;
  ASSERT_EQ(run_cli("run " + file, nullptr, &err), 0) << err;
  EXPECT_EQ(units_in("out"), (std::set<std::string>{"context-guided-select-adaptive-episode-1", "context-guided-select-adaptive-episode-4",
                                                    "context-guided-select-top2-episode-1", "context-guided-select-top2-episode-4"}));
  // The same bytes as `pwmerge route --episode` written to the same folder.
  fs::rename(path("out"), path("recipe-out"));
  fs::create_directories(path("out"));
  const std::string unit = "context-guided-select-top2-episode-4";
  ASSERT_EQ(run_cli("route --select top2 --episode 4 --context " + rb + "/contexts.safetensors --base " + rb + "/base --experts-dir " + rb +
                        "/experts --out " + path("out/" + unit)),
            0);
  expect_same_tree(path("recipe-out/" + unit), path("out/" + unit));
  // Its results and the report: the decision, its label, the confusion matrix and the k histogram.
  const InputJson result = read_json_file(path("recipe-out/results/" + unit + ".json"));
  EXPECT_EQ(result["route"]["k"], 2);
  EXPECT_EQ(result["route"]["selected"].size(), 2u);
  EXPECT_TRUE(result["route"].contains("label")) << "synth's contexts carry labels";
  const std::string html = read_text(path("recipe-out/report.html"));
  EXPECT_NE(html.find("id=\"confusion\""), std::string::npos);
  EXPECT_NE(html.find("id=\"k-histogram\""), std::string::npos);
  // Refusals: no episode, no contexts, an episode the file does not hold.
  fs::remove_all(path("out"));
  write_file(file, "experts_dir: " + rb + "/experts\ncontexts: " + rb + "/contexts.safetensors\noutput: {dir: out, format: adapter}\nmerges:\n  - {method: route}\n");
  EXPECT_NE(refusal("run " + file).find("key 'episode': is missing"), std::string::npos);
  write_file(file, "experts_dir: " + rb + "/experts\noutput: {dir: out, format: adapter}\nmerges:\n  - {method: route, episode: 0}\n");
  EXPECT_NE(refusal("run " + file).find("contexts: FILE"), std::string::npos);
  write_file(file, "experts_dir: " + rb + "/experts\ncontexts: " + rb + "/contexts.safetensors\noutput: {dir: out, format: adapter}\nmerges:\n  - {method: route, episode: 6}\n");
  EXPECT_NE(refusal("run --plan " + file).find("episode 6: "), std::string::npos);
  // score_precision is an axis like the others, its values the registry's.
  write_file(file, "experts_dir: " + rb + "/experts\ncontexts: " + rb + "/contexts.safetensors\noutput: {dir: out, format: adapter}\n"
                   "merges:\n  - {method: route, score_precision: [f32, bf16], episode: 0}\n");
  std::string plan;
  ASSERT_EQ(run_cli("run --plan " + file, &plan, &err), 0) << err;
  EXPECT_NE(plan.find("context-guided-score_precision-f32-episode-0"), std::string::npos) << plan;
  EXPECT_NE(plan.find("context-guided-score_precision-bf16-episode-0"), std::string::npos) << plan;
  write_file(file, "experts_dir: " + rb + "/experts\ncontexts: " + rb + "/contexts.safetensors\noutput: {dir: out, format: adapter}\n"
                   "merges:\n  - {method: route, score_precision: half, episode: 0}\n");
  EXPECT_NE(refusal("run --plan " + file).find("'half' is not one of"), std::string::npos);
}

TEST_F(RunRecipe, PlanChecksEverythingAndWritesNothing) {
  std::string out, err;
  const std::string good = recipe("  - {method: ties, density: [0.1, 0.2]}\n");
  ASSERT_EQ(run_cli("run --plan " + good, &out, &err), 0) << err;
  EXPECT_NE(out.find("ties-density-0.2"), std::string::npos) << out;
  EXPECT_FALSE(fs::exists(path("out")));
  // A missing expert.
  write_file(path("missing.yaml"), "base: " + bank() + "/base\nexperts:\n  - " + bank() + "/experts/expert-00\n  - " + path("nowhere") +
                                       "\noutput: {dir: out}\nmerges:\n  - {method: wa}\n");
  EXPECT_NE(refusal("run --plan " + path("missing.yaml")).find("nowhere"), std::string::npos);
  // An occupied destination.
  fs::create_directories(path("out/ties-density-0.1"));
  std::string occupied;
  EXPECT_NE(run_cli("run --plan " + good, nullptr, &occupied), 0);
  EXPECT_NE(occupied.find("does not hold this merge complete"), std::string::npos) << occupied;
  EXPECT_TRUE(fs::is_empty(path("out/ties-density-0.1")));
  fs::remove_all(path("out"));
  // --plan does not reduce raw calibration inputs, yet knows an ssr unit already written.
  const std::string with_ssr = recipe("  - {method: ssr}\n  - {method: wa}\n", "{dir: planned, format: adapter}");
  ASSERT_EQ(run_cli("run " + with_ssr), 0);
  ASSERT_EQ(run_cli("run --plan " + with_ssr, &out, &err), 0) << err;
  EXPECT_EQ(count_of(out, "(complete: skipped)"), 2u) << out;
  // An ssr entry without calibration data; a parameter the bank size rules out.
  write_file(path("nocalib.yaml"), "base: " + bank() + "/base\nexperts_dir: " + bank() + "/experts\noutput: {dir: out}\nmerges:\n  - {method: ssr}\n");
  EXPECT_NE(refusal("run --plan " + path("nocalib.yaml")).find("needs calibration data"), std::string::npos);
  EXPECT_NE(refusal("run --plan " + recipe("  - {method: nuslerp}\n")).find("recipe.yaml:"), std::string::npos);
}

TEST_F(RunRecipe, ParseRefusalsNameTheLineAndTheKey) {
  struct Case {
    std::string merges, expected;
  };
  const std::vector<Case> cases = {
      {"  - {method: ties, densty: 0.2}\n", "recipe.yaml:6: key 'densty': is not a recipe key here"},
      {"  - {method: ties, density: 1.5}\n", "recipe.yaml:6: key 'density': density = 1.5: must be in (0, 1]"},
      {"  - {method: ties, density: [0.1, 1.5]}\n", "key 'density': density = 1.5"},
      {"  - {method: ties, density: []}\n", "key 'density': is an empty list"},
      {"  - {method: ties, density: yes}\n", "key 'density': must be a finite number, got 'yes'"},
      {"  - {method: ties, gamma: 0.1}\n", "key 'gamma': is not a recipe key here"},
      {"  - {method: tiez}\n", "key 'method': 'tiez' is not a merge method"},
      {"  - {method: context-guided, k: 2}\n", "key 'k': is not a recipe key here"},
      {"  - {method: ties, sign_method: votes}\n", "key 'sign_method': 'votes' is not one of"},
      {"  - {method: tsv, space: knots}\n", "tsv does not run in space knots"},
      {"  - {method: ta, space: weight}\n", "key 'space': is not a recipe key here"},
      {"  - {method: dare, seed: -1}\n", "key 'seed': must be a non-negative integer"},
      {"  - {method: ta, lambda: [1, 1]}\n", "key 'lambda': lists a value twice"},
      {"  - {method: wa}\n  - {method: wa}\n", "recipe.yaml:7: the merge entry writes wa, as the entry at line 6 does"},
      {"  - {method: ties, density: 0.2, density: 0.3}\n", "key 'density': is given twice"},
      {"  - [ties\n", "is not valid YAML"},
  };
  for (const auto& c : cases) {
    const std::string err = refusal("run --plan " + recipe(c.merges));
    EXPECT_NE(err.find(c.expected), std::string::npos) << c.merges << " -> " << err;
  }
  write_file(path("top.yaml"), "base: " + bank() + "/base\nexperts_dir: x\nexpert: y\noutput: {dir: out}\nmerges: []\n");
  EXPECT_NE(refusal("run " + path("top.yaml")).find("top.yaml:3: key 'expert': is not a recipe key here"), std::string::npos);
  write_file(path("nooutput.yaml"), "experts_dir: " + bank() + "/experts\nmerges:\n  - {method: wa}\n");
  EXPECT_NE(refusal("run " + path("nooutput.yaml")).find("key 'output': is missing"), std::string::npos);
  write_file(path("format.yaml"), "experts_dir: " + bank() + "/experts\noutput: {dir: out, format: zip}\nmerges:\n  - {method: wa}\n");
  EXPECT_NE(refusal("run " + path("format.yaml")).find("format.yaml:2: key 'format': must be checkpoint or adapter"), std::string::npos);
}

}  // namespace
}  // namespace pwmerge::test

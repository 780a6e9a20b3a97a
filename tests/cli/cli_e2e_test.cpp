// End-to-end tests of the pwmerge CLI: synth -> static -> inspect -> verify, run as a user
// would run them (the built binary, through the shell). Every expected value is computed here,
// independently of libmerge: the experts' factors and scales are read from their files and the
// merged update is formed densely in double precision.
#include "merge/bank_fixture.h"
#include "util/test_util.h"

#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/formats/safetensors.h>
#include <pwmerge/formats/sha256.h>

#include <gtest/gtest.h>

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

constexpr std::size_t kExperts = 3;
constexpr std::size_t kModules = 120;

std::string q(const std::string& path) { return "'" + path + "'"; }

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

nlohmann::json load_json(const std::string& path) { return nlohmann::json::parse(slurp(path)); }

// Every regular file below `folder` as sorted relative paths.
std::vector<std::string> files_below(const std::string& folder) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(folder))
    if (e.is_regular_file()) out.push_back(fs::relative(e.path(), folder).generic_string());
  std::sort(out.begin(), out.end());
  return out;
}

// Names beside `path` that look like a pwmerge staging folder for it.
std::vector<std::string> staging_leftovers(const std::string& path) {
  std::vector<std::string> out;
  const std::string prefix = "." + fs::path(path).filename().string() + ".pwmerge-tmp-";
  for (const auto& e : fs::directory_iterator(fs::path(path).parent_path()))
    if (e.path().filename().string().rfind(prefix, 0) == 0) out.push_back(e.path().string());
  return out;
}

std::size_t non_empty_lines(const std::string& text) {
  std::size_t n = 0;
  std::stringstream ss(text);
  for (std::string line; std::getline(ss, line);)
    if (!line.empty()) ++n;
  return n;
}

// Round-to-nearest-even float -> bf16 -> float, written here so the test does not trust the
// library's conversion.
double round_to_bf16(double value) {
  const float f = static_cast<float>(value);
  std::uint32_t bits;
  std::memcpy(&bits, &f, 4);
  bits = (bits + 0x7FFFu + ((bits >> 16) & 1u)) & 0xFFFF0000u;
  float r;
  std::memcpy(&r, &bits, 4);
  return r;
}

// The 120 modules of the all-linear layout, spelled out from the paper's description.
std::vector<std::string> expected_modules() {
  const char* suffixes[] = {"attn1.to_q", "attn1.to_k", "attn1.to_v", "attn1.to_out.0", "ff.net.0.proj", "ff.net.2"};
  std::vector<std::string> out;
  for (int b = 0; b < 16; ++b)
    for (const char* s : suffixes) out.push_back("action_head.model.transformer_blocks." + std::to_string(b) + "." + s);
  for (int b = 0; b < 4; ++b)
    for (const char* s : suffixes) out.push_back("action_head.vl_self_attention.transformer_blocks." + std::to_string(b) + "." + s);
  std::sort(out.begin(), out.end());
  return out;
}

bool is_gr00t_frozen(const std::string& name) {
  for (const char* p : {"action_head.action_encoder.", "action_head.action_decoder.", "action_head.state_encoder."})
    if (name.rfind(p, 0) == 0) return true;
  return false;
}

// One expert as read straight from its folder.
struct ExpertFiles {
  std::string name;
  SafetensorsFile weights;
  double scale;
};

ExpertFiles open_expert(const std::string& folder) {
  const nlohmann::json config = load_json(folder + "/adapter_config.json");
  // The independent computation below uses the plain alpha/r rule; make sure it applies.
  EXPECT_FALSE(config.value("use_rslora", false)) << folder;
  EXPECT_TRUE(config["rank_pattern"].empty()) << folder;
  EXPECT_TRUE(config["alpha_pattern"].empty()) << folder;
  const double scale = config["lora_alpha"].get<double>() / config["r"].get<double>();
  return {fs::path(folder).filename().string(), SafetensorsFile::open(folder + "/adapter_model.safetensors"), scale};
}

// dW_t = (alpha/r) B_t A_t for one module, in double.
Eigen::MatrixXd expert_update(const ExpertFiles& e, const std::string& module) {
  const std::string key = "base_model.model." + module;
  const Eigen::MatrixXd a = read_matrix(e.weights, key + ".lora_A.weight");
  const Eigen::MatrixXd b = read_matrix(e.weights, key + ".lora_B.weight");
  return e.scale * (b * a);
}

Eigen::MatrixXd combined_update(const std::vector<ExpertFiles>& experts, const std::string& module, const std::vector<double>& c) {
  Eigen::MatrixXd sum;
  for (std::size_t t = 0; t < experts.size(); ++t) {
    if (!experts[t].weights.find("base_model.model." + module + ".lora_A.weight")) continue;
    const Eigen::MatrixXd d = expert_update(experts[t], module);
    if (sum.size() == 0) sum = Eigen::MatrixXd::Zero(d.rows(), d.cols());
    sum += c[t] * d;
  }
  return sum;
}

Eigen::MatrixXd tensor_of(const Checkpoint& ckpt, const std::string& name) {
  const TensorLocation* where = ckpt.find(name);
  if (!where) throw std::runtime_error("no tensor " + name + " in " + ckpt.folder());
  return read_matrix(ckpt.shards()[where->shard], name);
}

bool same_bytes(const Checkpoint& a, const Checkpoint& b, const std::string& name) {
  const TensorLocation* wa = a.find(name);
  const TensorLocation* wb = b.find(name);
  if (!wa || !wb) return false;
  const auto da = a.data(*wa), db = b.data(*wb);
  return wa->tensor->dtype == wb->tensor->dtype && wa->tensor->shape == wb->tensor->shape &&
         std::equal(da.begin(), da.end(), db.begin(), db.end());
}

// Checks every adapted module of a bf16 checkpoint output against W0 + sum_t c_t dW_t computed
// here in double: each element within half a bf16 ulp (+ fp32 noise), and nearly all equal to the
// independently rounded value.
void expect_bf16_fold(const std::string& base_dir, const std::string& out_dir, const std::vector<ExpertFiles>& experts,
                      const std::vector<double>& c) {
  const Checkpoint base = Checkpoint::open(base_dir);
  const Checkpoint out = Checkpoint::open(out_dir);
  std::size_t elements = 0, exact = 0, changed = 0;
  for (const auto& module : expected_modules()) {
    const std::string name = module + ".weight";
    ASSERT_EQ(out.find(name)->tensor->dtype, Dtype::kBF16) << name;
    const Eigen::MatrixXd w0 = tensor_of(base, name);
    const Eigen::MatrixXd expected = w0 + combined_update(experts, module, c);
    const Eigen::MatrixXd merged = tensor_of(out, name);
    ASSERT_EQ(merged.rows(), expected.rows()) << name;
    ASSERT_EQ(merged.cols(), expected.cols()) << name;
    const double tiny = 1e-6 * expected.cwiseAbs().maxCoeff();
    for (Eigen::Index i = 0; i < expected.size(); ++i) {
      const double e = expected.data()[i], got = merged.data()[i];
      ASSERT_LE(std::abs(got - e), std::ldexp(std::abs(e), -8) + tiny)
          << name << " element " << i << ": merged " << got << ", expected " << e;
      exact += got == round_to_bf16(e);
      changed += got != w0.data()[i];
      ++elements;
    }
  }
  // Rounding W0 + dW computed in fp32 and in fp64 agrees except right at bf16 midpoints.
  EXPECT_GE(static_cast<double>(exact), 0.995 * static_cast<double>(elements));
  // The update is large enough to show in bf16, so the comparison above means something.
  EXPECT_GE(static_cast<double>(changed), 0.5 * static_cast<double>(elements));
}

class CliE2E : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir();
    std::string out, err;
    const int rc = run_cli("synth --profile gr00t-n1.5-tiny --experts " + std::to_string(kExperts) + " --out " + q(bank()), &out, &err);
    ASSERT_EQ(rc, 0) << err;
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }

  static std::string bank() { return *dir_ / "bank"; }
  static std::string base() { return bank() + "/base"; }
  static std::string experts_dir() { return bank() + "/experts"; }
  static std::string expert(std::size_t t) {
    char name[16];
    std::snprintf(name, sizeof name, "expert-%02zu", t);
    return experts_dir() + "/" + name;
  }
  static std::vector<ExpertFiles> experts() {
    std::vector<ExpertFiles> out;
    for (std::size_t t = 0; t < kExperts; ++t) out.push_back(open_expert(expert(t)));
    return out;
  }

  // The plain WA checkpoint, made once per process on first use (do not modify it).
  static const std::string& wa_output() {
    static std::string path;
    if (path.empty()) {
      path = *dir_ / "wa";
      std::string out, err;
      const int rc = run_cli("static --method wa --base " + q(base()) + " --experts-dir " + q(experts_dir()) + " --out " + q(path) + " --json", &out, &err);
      EXPECT_EQ(rc, 0) << err;
      wa_json_ = out;
    }
    return path;
  }
  static const std::string& wa_json() {
    wa_output();
    return wa_json_;
  }

  // A private copy of the WA output, for tests that tamper with it.
  std::string copy_of_wa_output() {
    const std::string dst = scratch_ / "wa-copy";
    fs::copy(wa_output(), dst, fs::copy_options::recursive);
    return dst;
  }

  // A copy of the bank's experts folder, for tests that break one expert.
  std::string copy_of_experts() {
    const std::string dst = scratch_ / "experts";
    fs::copy(experts_dir(), dst, fs::copy_options::recursive);
    return dst;
  }

  static std::string static_cmd(const std::string& extra, const std::string& out) {
    return "static --base " + q(base()) + " --experts-dir " + q(experts_dir()) + " " + extra + " --out " + q(out);
  }

  TempDir scratch_;

 private:
  static TempDir* dir_;
  static std::string wa_json_;
};
TempDir* CliE2E::dir_ = nullptr;
std::string CliE2E::wa_json_;

// ---------------------------------------------------------------------------------------------
// Checkpoint output

TEST_F(CliE2E, WaCheckpointJsonSummary) {
  const nlohmann::json j = nlohmann::json::parse(wa_json());
  const nlohmann::json index = load_json(base() + "/model.safetensors.index.json");
  const std::size_t tensors = index["weight_map"].size();
  EXPECT_EQ(j["command"], "static");
  EXPECT_EQ(j["method"], "wa");
  EXPECT_EQ(j["parameters"]["method"], "wa");
  EXPECT_EQ(j["parameters"]["experts"], (nlohmann::json{"expert-00", "expert-01", "expert-02"}));
  EXPECT_EQ(j["parameters"]["lambda"].get<double>(), 1.0);
  ASSERT_EQ(j["inputs"]["experts"].size(), kExperts);
  for (std::size_t t = 0; t < kExperts; ++t) {
    EXPECT_EQ(j["inputs"]["experts"][t]["name"], fs::path(expert(t)).filename().string());
    EXPECT_EQ(j["inputs"]["experts"][t]["modules"].get<std::size_t>(), kModules);
  }
  EXPECT_EQ(j["outputs"]["format"], "checkpoint");
  EXPECT_EQ(j["outputs"]["merged_tensors"].get<std::size_t>(), kModules);
  EXPECT_EQ(j["outputs"]["copied_tensors"].get<std::size_t>(), tensors - kModules);
  EXPECT_EQ(j["outputs"]["copied_shards"].get<std::size_t>(), 1u);  // shard 3 holds no adapted tensor
  // One lambda, one output folder: the destination itself.
  ASSERT_EQ(j["outputs"]["outputs"].size(), 1u);
  const nlohmann::json& only = j["outputs"]["outputs"][0];
  EXPECT_EQ(only["lambda"].get<double>(), 1.0);
  EXPECT_EQ(only["out_dir"].get<std::string>(), wa_output());
  EXPECT_TRUE(only["interface"]["verified"].get<bool>());
  EXPECT_EQ(only["interface"]["checks"], "enforced");
  EXPECT_EQ(j["outputs"]["modules"].size(), kModules);
  EXPECT_GT(j["peak_rss_bytes"].get<std::uint64_t>(), 0u);
  EXPECT_GT(j["timings"]["total_s"].get<double>(), 0.0);
  // The files it reports are the files on disk, with their sizes and digests.
  std::vector<std::string> reported;
  for (const auto& f : only["files"]) {
    const std::string path = f["path"].get<std::string>();
    reported.push_back(path);
    EXPECT_EQ(f["bytes"].get<std::uint64_t>(), fs::file_size(wa_output() + "/" + path)) << path;
    EXPECT_EQ(f["sha256"].get<std::string>(), sha256_file(wa_output() + "/" + path)) << path;
  }
  std::vector<std::string> on_disk = files_below(wa_output());
  on_disk.erase(std::remove(on_disk.begin(), on_disk.end(), "pwmerge.json"), on_disk.end());
  std::sort(reported.begin(), reported.end());
  EXPECT_EQ(reported, on_disk);
}

TEST_F(CliE2E, WaCheckpointEqualsIndependentFoldOfTheMean) {
  const std::vector<double> c(kExperts, 1.0 / kExperts);
  expect_bf16_fold(base(), wa_output(), experts(), c);
}

TEST_F(CliE2E, WaCheckpointSpotChecksNamedModules) {
  // The three module kinds named in the issue, checked explicitly (the full sweep is above).
  const Checkpoint b = Checkpoint::open(base());
  const Checkpoint o = Checkpoint::open(wa_output());
  const auto ex = experts();
  const std::vector<double> c(kExperts, 1.0 / kExperts);
  for (const std::string module : {"action_head.model.transformer_blocks.0.attn1.to_k",           // cross-attention: vision-language width in
                                   "action_head.vl_self_attention.transformer_blocks.2.ff.net.2",  // in = 4x out
                                   "action_head.model.transformer_blocks.7.ff.net.0.proj"}) {     // out = 4x in
    const Eigen::MatrixXd w0 = tensor_of(b, module + ".weight");
    const Eigen::MatrixXd expected = w0 + combined_update(ex, module, c);
    const Eigen::MatrixXd merged = tensor_of(o, module + ".weight");
    const Eigen::MatrixXd dw = expected - w0;
    // bf16 keeps about 2^-9 relative per element.
    EXPECT_LT((merged - expected).norm(), std::ldexp(expected.norm(), -8)) << module;
    EXPECT_LT((merged - expected).cwiseAbs().maxCoeff(), std::ldexp(expected.cwiseAbs().maxCoeff(), -8) + 1e-9) << module;
    // The update itself is recovered, not just W0: merged - W0 points along dW.
    const Eigen::MatrixXd got = merged - w0;
    EXPECT_LT((got - dw).norm(), 0.1 * dw.norm()) << module;
    EXPECT_GT(got.cwiseProduct(dw).sum() / (got.norm() * dw.norm()), 0.99) << module;
  }
  // Cross-attention to_k takes the vision-language width, its self-attention sibling does not.
  EXPECT_NE(b.find("action_head.model.transformer_blocks.0.attn1.to_k.weight")->tensor->shape[1],
            b.find("action_head.model.transformer_blocks.1.attn1.to_k.weight")->tensor->shape[1]);
}

TEST_F(CliE2E, WaCheckpointCopiesEverythingElseByteForByte) {
  const Checkpoint b = Checkpoint::open(base());
  const Checkpoint o = Checkpoint::open(wa_output());
  const std::vector<std::string> modules = expected_modules();
  const std::set<std::string> adapted = [&] {
    std::set<std::string> s;
    for (const auto& m : modules) s.insert(m + ".weight");
    return s;
  }();
  // Same shards, same tensor order in each.
  ASSERT_EQ(o.shard_names(), b.shard_names());
  for (std::size_t s = 0; s < b.shards().size(); ++s) {
    const auto& bt = b.shards()[s].tensors();
    const auto& ot = o.shards()[s].tensors();
    ASSERT_EQ(bt.size(), ot.size());
    for (std::size_t i = 0; i < bt.size(); ++i) EXPECT_EQ(bt[i].name, ot[i].name);
    EXPECT_EQ(o.shards()[s].metadata().at("format"), "pt");
  }
  std::size_t untouched = 0, norm = 0, bias = 0, proj_out = 0;
  for (const auto& shard : b.shards())
    for (const auto& t : shard.tensors()) {
      if (adapted.count(t.name)) continue;
      EXPECT_TRUE(same_bytes(b, o, t.name)) << t.name;
      ++untouched;
      norm += t.name.find("norm1.linear.") != std::string::npos;
      bias += t.name.size() > 5 && t.name.compare(t.name.size() - 5, 5, ".bias") == 0;
      proj_out += t.name.find("proj_out_") != std::string::npos;
    }
  EXPECT_EQ(untouched, b.tensor_count() - kModules);
  EXPECT_EQ(norm, 32u);  // weight and bias of norm1.linear in 16 DiT blocks
  EXPECT_GT(bias, kModules);
  EXPECT_EQ(proj_out, 4u);
  // Shard 3 holds no adapted tensor: copied whole.
  const std::string shard3 = shard_file_name(3, 3);
  EXPECT_EQ(read_file(wa_output() + "/" + shard3), read_file(base() + "/" + shard3));
  // Every non-tensor file of the base, byte for byte, but the normalization: the experts'
  // shared file (new_embodiment), not the base's pre-training embodiments.
  for (const std::string f : {"config.json", "model.safetensors.index.json"})
    EXPECT_EQ(read_file(wa_output() + "/" + f), read_file(base() + "/" + f)) << f;
  const std::string meta = "/experiment_cfg/metadata.json";
  EXPECT_EQ(read_file(wa_output() + meta), read_file(expert(0) + meta));
  EXPECT_NE(read_file(wa_output() + meta), read_file(base() + meta));
  EXPECT_EQ(read_gr00t_metadata(wa_output() + meta).embodiment_tags, (std::vector<std::string>{"new_embodiment"}));
  EXPECT_EQ(read_gr00t_metadata(base() + meta).embodiment_tags, (std::vector<std::string>{"gr1", "oxe_droid", "agibot_genie1"}));
  std::vector<std::string> expected_files = files_below(base());
  expected_files.push_back("pwmerge.json");
  expected_files.push_back("README.md");  // the merge's model card
  std::sort(expected_files.begin(), expected_files.end());
  EXPECT_EQ(files_below(wa_output()), expected_files);
}

TEST_F(CliE2E, ModelCardFollowsTheHubConvention) {
  // Front matter as the Hub reads it (huggingface_hub's ModelCard: YAML between --- lines).
  const std::string card = slurp(wa_output() + "/README.md");
  EXPECT_EQ(card.rfind("---\nbase_model: \"base\"\nlibrary_name: transformers\ntags:\n- merge\n- lora\n- pwmerge\n- \"wa\"\n---\n", 0), 0u) << card;
  const nlohmann::json m = load_json(wa_output() + "/pwmerge.json");
  for (const auto& e : m["inputs"]["experts"]) {
    for (const auto& f : e["files"]) {
      if (f["path"] != "adapter_model.safetensors") continue;
      EXPECT_NE(card.find("| " + e["name"].get<std::string>() + " | `" + f["sha256"].get<std::string>() + "` |"), std::string::npos) << card;
    }
  }
  EXPECT_NE(card.find("14 frozen tensors and 1 frozen files, verified identical"), std::string::npos) << card;
  bool listed = false;
  for (const auto& f : m["outputs"]) listed = listed || f["path"] == "README.md";
  EXPECT_TRUE(listed) << "the card is an output the manifest hashes";
  // An adapter's card is PEFT's kind.
  const std::string adapter = scratch_ / "card-adapter";
  ASSERT_EQ(run_cli("static --method ties --format adapter --experts-dir " + q(experts_dir()) + " --out " + q(adapter)), 0);
  const std::string adapter_card = slurp(adapter + "/README.md");
  EXPECT_EQ(adapter_card.rfind("---\nlibrary_name: peft\n", 0), 0u) << adapter_card;
  EXPECT_NE(adapter_card.find("| density | 0.2 |"), std::string::npos) << adapter_card;
}

TEST_F(CliE2E, WaCheckpointManifestAndVerify) {
  const nlohmann::json m = load_json(wa_output() + "/pwmerge.json");
  EXPECT_EQ(m["tool"]["name"], "pwmerge");
  EXPECT_EQ(m["format"], "checkpoint");
  EXPECT_EQ(m["merge"]["method"], "wa");
  EXPECT_EQ(m["merge"]["lambda"].get<double>(), 1.0);
  EXPECT_EQ(m["modules"].size(), kModules);
  EXPECT_EQ(m["inputs"]["experts"].size(), kExperts);
  // Frozen tensors recorded: exactly the base's action encoder/decoder and state encoder.
  const nlohmann::json index = load_json(base() + "/model.safetensors.index.json");
  std::set<std::string> frozen_in_base;
  for (const auto& [name, shard] : index["weight_map"].items())
    if (is_gr00t_frozen(name)) frozen_in_base.insert(name);
  std::set<std::string> frozen_recorded;
  for (const auto& f : m["interface"]["frozen_tensors"]) frozen_recorded.insert(f["name"].get<std::string>());
  EXPECT_FALSE(frozen_in_base.empty());
  EXPECT_EQ(frozen_recorded, frozen_in_base);
  EXPECT_TRUE(m["interface"]["verified"].get<bool>());
  ASSERT_EQ(m["interface"]["frozen_files"].size(), 1u);
  EXPECT_EQ(m["interface"]["frozen_files"][0]["sha256"], sha256_file(expert(0) + "/experiment_cfg/metadata.json"));
  EXPECT_EQ(m["interface"]["frozen_files"][0]["source"], "experts");
  // Of a run folder only the files pwmerge reads are inputs (not checkpoint-2000/, trainer_state.json).
  std::vector<std::string> read;
  for (const auto& f : m["inputs"]["experts"][0]["files"]) read.push_back(f["path"].get<std::string>());
  EXPECT_EQ(read, (std::vector<std::string>{"adapter_config.json", "adapter_model.safetensors", "experiment_cfg/metadata.json"}));

  std::string out, err;
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(wa_output()), &out, &err), 0) << err;
  EXPECT_EQ(run_cli("verify --json --base " + q(base()) + " " + q(wa_output()), &out, &err), 0) << err;
  const nlohmann::json v = nlohmann::json::parse(out);
  EXPECT_TRUE(v["ok"].get<bool>());
  EXPECT_EQ(v["frozen_tensors_checked"].get<std::size_t>(), frozen_in_base.size());
  EXPECT_EQ(v["frozen_files_checked"].get<std::size_t>(), 1u);
}

TEST_F(CliE2E, TaWithWeightsAndLambdaEqualsTheScaledSum) {
  const std::string out_dir = scratch_ / "ta";
  std::string out, err;
  ASSERT_EQ(run_cli(static_cmd("--method ta --weights 0.5,2,1.25 --lambda 0.3", out_dir), &out, &err), 0) << err;
  expect_bf16_fold(base(), out_dir, experts(), {0.3 * 0.5, 0.3 * 2.0, 0.3 * 1.25});
  const nlohmann::json m = load_json(out_dir + "/pwmerge.json");
  EXPECT_EQ(m["merge"]["method"], "ta");
  EXPECT_DOUBLE_EQ(m["merge"]["lambda"].get<double>(), 0.3);
  EXPECT_EQ(m["merge"]["weights"], (nlohmann::json{0.5, 2.0, 1.25}));
}

TEST_F(CliE2E, ZeroWeightExpertIsLeftOutOfAnAdapter) {
  // Its factors are not stored as zero columns: rank 8 * (experts - 1), update = the others'.
  const std::string out_dir = scratch_ / "ta-zero-weight";
  std::string err;
  ASSERT_EQ(run_cli("static --method ta --weights 1,0,0.5 --format adapter --experts-dir " + q(experts_dir()) + " --out " + q(out_dir), nullptr, &err), 0)
      << err;
  const PeftAdapter adapter = PeftAdapter::open(out_dir);
  ASSERT_EQ(adapter.modules().size(), kModules);
  const auto ex = experts();
  for (const auto& m : adapter.modules()) {
    EXPECT_EQ(m.rank(), (kExperts - 1) * 8) << m.module;
    const Eigen::MatrixXd applied = read_matrix(adapter.weights(), m.b->name) * read_matrix(adapter.weights(), m.a->name);
    const Eigen::MatrixXd expected = combined_update(ex, m.module, {1.0, 0.0, 0.5});
    EXPECT_LT((applied - expected).norm(), 1e-5 * expected.norm()) << m.module;
  }
}

TEST_F(CliE2E, WaWithWeightsDividesByTheirSum) {
  const std::string out_dir = scratch_ / "wa-weights";
  std::string out, err;
  ASSERT_EQ(run_cli(static_cmd("--method wa --weights 1,2,3", out_dir), &out, &err), 0) << err;
  expect_bf16_fold(base(), out_dir, experts(), {1.0 / 6, 2.0 / 6, 3.0 / 6});
}

TEST_F(CliE2E, LambdaListWritesOneVerifiedCheckpointPerValue) {
  const std::string out_dir = scratch_ / "sweep";
  std::string out, err;
  ASSERT_EQ(run_cli(static_cmd("--method ta --lambda 0.25,1.5", out_dir) + " --json", &out, &err), 0) << err;
  const nlohmann::json j = nlohmann::json::parse(out);
  ASSERT_EQ(j["outputs"]["outputs"].size(), 2u);
  const auto ex = experts();
  for (const double lambda : {0.25, 1.5}) {
    const std::string folder = out_dir + "/lambda-" + (lambda == 0.25 ? std::string("0.25") : std::string("1.5"));
    ASSERT_TRUE(fs::exists(folder + "/pwmerge.json")) << folder;
    EXPECT_DOUBLE_EQ(load_json(folder + "/pwmerge.json")["merge"]["lambda"].get<double>(), lambda);
    expect_bf16_fold(base(), folder, ex, std::vector<double>(kExperts, lambda));
    EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(folder), &out, &err), 0) << folder << ": " << err;
    // Untouched shard and files copied verbatim into every variant.
    EXPECT_EQ(read_file(folder + "/" + shard_file_name(3, 3)), read_file(base() + "/" + shard_file_name(3, 3)));
  }
}

TEST_F(CliE2E, DtypeF32StoresMergedTensorsInF32AndFixesTheIndex) {
  const std::string out_dir = scratch_ / "f32";
  std::string out, err;
  ASSERT_EQ(run_cli(static_cmd("--method wa --dtype f32", out_dir), &out, &err), 0) << err;
  const Checkpoint b = Checkpoint::open(base());
  const Checkpoint o = Checkpoint::open(out_dir);
  const auto ex = experts();
  const std::vector<double> c(kExperts, 1.0 / kExperts);
  std::uint64_t data = 0;
  for (const auto& shard : o.shards())
    for (const auto& t : shard.tensors()) data += t.byte_size();
  for (const auto& module : expected_modules()) {
    const std::string name = module + ".weight";
    ASSERT_EQ(o.find(name)->tensor->dtype, Dtype::kF32) << name;
    const Eigen::MatrixXd expected = tensor_of(b, name) + combined_update(ex, module, c);
    EXPECT_LT((tensor_of(o, name) - expected).cwiseAbs().maxCoeff(), 1e-5 * expected.cwiseAbs().maxCoeff()) << name;
  }
  EXPECT_TRUE(same_bytes(b, o, "action_head.model.transformer_blocks.0.norm1.linear.weight"));
  EXPECT_EQ(o.find("action_head.model.transformer_blocks.0.norm1.linear.weight")->tensor->dtype, Dtype::kBF16);
  const nlohmann::json index = load_json(out_dir + "/model.safetensors.index.json");
  EXPECT_EQ(index["metadata"]["total_size"].get<std::uint64_t>(), data);
  EXPECT_EQ(index["weight_map"], load_json(base() + "/model.safetensors.index.json")["weight_map"]);
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(out_dir), &out, &err), 0) << err;
}

TEST_F(CliE2E, ExpertNotAdaptingAModuleContributesZeroToTheMean) {
  // A small hand-built bank: e1 adapts both layers, e2 only the first.
  BaseSpec spec;
  spec.weights["layer1.weight"] = random_matrix(6, 5, 1);
  spec.weights["layer2.weight"] = random_matrix(4, 6, 2);
  const std::string base_dir = write_base(scratch_ / "base", spec);
  ExpertSpec e1{"e1", lora_config(2, 4, {"layer1", "layer2"}), {}, ""};
  e1.factors["layer1"] = {random_matrix(2, 5, 3), random_matrix(6, 2, 4)};
  e1.factors["layer2"] = {random_matrix(2, 6, 5), random_matrix(4, 2, 6)};
  ExpertSpec e2{"e2", lora_config(3, 3, {"layer1"}), {}, ""};
  e2.factors["layer1"] = {random_matrix(3, 5, 7), random_matrix(6, 3, 8)};
  write_expert(scratch_ / "experts", e1);
  write_expert(scratch_ / "experts", e2);
  const std::string out_dir = scratch_ / "out";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method wa --base " + q(base_dir) + " --experts-dir " + q(scratch_ / "experts") + " --out " + q(out_dir), &out, &err), 0) << err;
  // Factors round-trip through f32 files; compute from the stored values.
  auto f32 = [](const Eigen::MatrixXd& m) { return Eigen::MatrixXd(m.cast<float>().cast<double>()); };
  const Eigen::MatrixXd d1_layer1 = 2.0 * f32(e1.factors["layer1"].second) * f32(e1.factors["layer1"].first);
  const Eigen::MatrixXd d2_layer1 = 1.0 * f32(e2.factors["layer1"].second) * f32(e2.factors["layer1"].first);
  const Eigen::MatrixXd d1_layer2 = 2.0 * f32(e1.factors["layer2"].second) * f32(e1.factors["layer2"].first);
  const Checkpoint o = Checkpoint::open(out_dir);
  const Eigen::MatrixXd want1 = f32(spec.weights["layer1.weight"]) + (d1_layer1 + d2_layer1) / 2.0;
  const Eigen::MatrixXd want2 = f32(spec.weights["layer2.weight"]) + d1_layer2 / 2.0;
  EXPECT_LT((tensor_of(o, "layer1.weight") - want1).cwiseAbs().maxCoeff(), 1e-6 * want1.cwiseAbs().maxCoeff());
  EXPECT_LT((tensor_of(o, "layer2.weight") - want2).cwiseAbs().maxCoeff(), 1e-6 * want2.cwiseAbs().maxCoeff());
}

// ---------------------------------------------------------------------------------------------
// Adapter output

TEST_F(CliE2E, AdapterOutputAppliedEqualsTheDenseMean) {
  const std::string out_dir = scratch_ / "adapter";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method wa --format adapter --experts-dir " + q(experts_dir()) + " --out " + q(out_dir) + " --json", &out, &err), 0) << err;
  const nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["outputs"]["format"], "adapter");
  EXPECT_EQ(j["outputs"]["merged_tensors"].get<std::size_t>(), kModules);
  EXPECT_TRUE(j["inputs"]["base"].is_null());

  const nlohmann::json config = load_json(out_dir + "/adapter_config.json");
  const PeftAdapter adapter = PeftAdapter::open(out_dir);
  ASSERT_EQ(adapter.modules().size(), kModules);
  const auto ex = experts();
  const std::vector<double> c(kExperts, 1.0 / kExperts);
  std::vector<std::string> names;
  for (const auto& m : adapter.modules()) {
    names.push_back(m.module);
    // Scale from the written config (rank/alpha patterns applied by hand).
    double r = config["r"].get<double>(), alpha = config["lora_alpha"].get<double>();
    for (const auto& [pattern, value] : config["rank_pattern"].items())
      if (std::regex_match(m.module, std::regex("(.*\\.)?(" + pattern + ")"))) { r = value.get<double>(); break; }
    for (const auto& [pattern, value] : config["alpha_pattern"].items())
      if (std::regex_match(m.module, std::regex("(.*\\.)?(" + pattern + ")"))) { alpha = value.get<double>(); break; }
    EXPECT_DOUBLE_EQ(alpha / r, 1.0) << m.module;  // pwmerge writes scale 1
    EXPECT_EQ(m.rank(), kExperts * 8) << m.module;
    const std::string key = "base_model.model." + m.module;
    const Eigen::MatrixXd applied = (alpha / r) * read_matrix(adapter.weights(), key + ".lora_B.weight") *
                                    read_matrix(adapter.weights(), key + ".lora_A.weight");
    const Eigen::MatrixXd expected = combined_update(ex, m.module, c);
    ASSERT_EQ(applied.rows(), expected.rows());
    ASSERT_EQ(applied.cols(), expected.cols());
    EXPECT_LT((applied - expected).norm(), 1e-5 * expected.norm()) << m.module;
    EXPECT_LT((applied - expected).cwiseAbs().maxCoeff(), 1e-5 * expected.cwiseAbs().maxCoeff()) << m.module;
  }
  EXPECT_EQ(names, expected_modules());
  // Frozen normalization travels with the adapter, verbatim.
  EXPECT_EQ(read_file(out_dir + "/experiment_cfg/metadata.json"), read_file(expert(0) + "/experiment_cfg/metadata.json"));
  EXPECT_TRUE(fs::exists(out_dir + "/pwmerge.json"));
}

TEST_F(CliE2E, AdapterOutRankTruncatesAndReportsDroppedEnergy) {
  const std::string out_dir = scratch_ / "adapter4";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method wa --format adapter --out-rank 4 --experts-dir " + q(experts_dir()) + " --out " + q(out_dir) + " --json", &out, &err), 0) << err;
  const nlohmann::json config = load_json(out_dir + "/adapter_config.json");
  EXPECT_EQ(config["r"].get<int>(), 4);
  EXPECT_DOUBLE_EQ(config["lora_alpha"].get<double>(), 4.0);
  EXPECT_TRUE(config["rank_pattern"].empty());
  const nlohmann::json manifest = load_json(out_dir + "/pwmerge.json");
  EXPECT_EQ(manifest["out_rank"].get<int>(), 4);
  std::map<std::string, double> dropped;
  for (const auto& m : manifest["modules"]) {
    EXPECT_EQ(m["rank"].get<int>(), 4);
    const double d = m["dropped_energy_fraction"].get<double>();
    EXPECT_GE(d, 0.0);
    EXPECT_LE(d, 1.0);
    dropped[m["module"].get<std::string>()] = d;
  }
  ASSERT_EQ(dropped.size(), kModules);
  // The --json summary reports the same per-module figures.
  const nlohmann::json summary = nlohmann::json::parse(out);
  ASSERT_EQ(summary["outputs"]["modules"].size(), kModules);
  for (const auto& m : summary["outputs"]["modules"]) {
    EXPECT_EQ(m["rank"].get<int>(), 4);
    EXPECT_DOUBLE_EQ(m.value("dropped_energy_fraction", 0.0), dropped.at(m["module"].get<std::string>()));
  }

  const PeftAdapter adapter = PeftAdapter::open(out_dir);
  ASSERT_EQ(adapter.modules().size(), kModules);
  const auto ex = experts();
  const std::vector<double> c(kExperts, 1.0 / kExperts);
  for (const auto& m : adapter.modules()) {
    EXPECT_EQ(m.rank(), 4u) << m.module;
    const std::string key = "base_model.model." + m.module;
    const Eigen::MatrixXd applied = read_matrix(adapter.weights(), key + ".lora_B.weight") * read_matrix(adapter.weights(), key + ".lora_A.weight");
    const Eigen::MatrixXd expected = combined_update(ex, m.module, c);
    // Eckart-Young, computed here: the best rank-4 approximation and its dropped energy.
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(expected, Eigen::ComputeThinU | Eigen::ComputeThinV);
    const Eigen::VectorXd s = svd.singularValues();
    const double total = s.squaredNorm(), kept = s.head(4).squaredNorm();
    const Eigen::MatrixXd best = svd.matrixU().leftCols(4) * s.head(4).asDiagonal() * svd.matrixV().leftCols(4).transpose();
    EXPECT_NEAR(dropped.at(m.module), (total - kept) / total, 1e-5) << m.module;
    EXPECT_LT((applied - best).norm(), 1e-4 * expected.norm()) << m.module;
    EXPECT_NEAR((expected - applied).squaredNorm() / total, (total - kept) / total, 1e-4) << m.module;
  }
}

// ---------------------------------------------------------------------------------------------
// Determinism

TEST_F(CliE2E, SameBytesWhateverTheThreadCountAndRun) {
  std::string out, err;
  const std::string t1 = scratch_ / "t1", t2 = scratch_ / "t2", t2b = scratch_ / "t2b";
  ASSERT_EQ(run_cli(static_cmd("--method wa --threads 1", t1), &out, &err), 0) << err;
  ASSERT_EQ(run_cli(static_cmd("--method wa --threads 2", t2), &out, &err), 0) << err;
  ASSERT_EQ(run_cli(static_cmd("--method wa --threads 2", t2b), &out, &err), 0) << err;
  const auto files = files_below(t1);
  ASSERT_EQ(files_below(t2), files);
  ASSERT_EQ(files_below(t2b), files);
  ASSERT_TRUE(std::count(files.begin(), files.end(), "pwmerge.json"));
  for (const auto& f : files) {
    const auto bytes = read_file(t1 + "/" + f);
    EXPECT_EQ(read_file(t2 + "/" + f), bytes) << f << " differs between --threads 1 and --threads 2";
    EXPECT_EQ(read_file(t2b + "/" + f), bytes) << f << " differs between two identical runs";
  }
}

TEST_F(CliE2E, AdapterSameBytesWhateverTheThreadCount) {
  std::string out, err;
  const std::string a1 = scratch_ / "a1", a2 = scratch_ / "a2";
  const std::string cmd = "static --method ta --weights 1,0.5,2 --format adapter --experts-dir " + q(experts_dir());
  ASSERT_EQ(run_cli(cmd + " --threads 1 --out " + q(a1), &out, &err), 0) << err;
  ASSERT_EQ(run_cli(cmd + " --threads 2 --out " + q(a2), &out, &err), 0) << err;
  const auto files = files_below(a1);
  ASSERT_EQ(files_below(a2), files);
  for (const auto& f : files) EXPECT_EQ(read_file(a2 + "/" + f), read_file(a1 + "/" + f)) << f;
}

// ---------------------------------------------------------------------------------------------
// Destination handling

TEST_F(CliE2E, ExistingDestinationIsRefusedWithoutForceAndReplacedWithIt) {
  const std::string dst = scratch_ / "existing";
  write_file(dst + "/keep.txt", std::string("mine\n"));
  std::string out, err;
  EXPECT_EQ(run_cli(static_cmd("--method wa", dst), &out, &err), 2);
  EXPECT_NE(err.find("--force"), std::string::npos) << err;
  EXPECT_EQ(files_below(dst), std::vector<std::string>{"keep.txt"});
  EXPECT_EQ(slurp(dst + "/keep.txt"), "mine\n");
  EXPECT_TRUE(staging_leftovers(dst).empty());

  ASSERT_EQ(run_cli(static_cmd("--method wa --force", dst), &out, &err), 0) << err;
  EXPECT_FALSE(fs::exists(dst + "/keep.txt"));
  expect_same_output_elsewhere(dst, wa_output());
  EXPECT_TRUE(staging_leftovers(dst).empty());
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(dst), &out, &err), 0) << err;
}

// ---------------------------------------------------------------------------------------------
// The frozen action interface

TEST_F(CliE2E, ExpertWithChangedStatisticIsRefusedAndNothingIsWritten) {
  const std::string experts_copy = copy_of_experts();
  const std::string meta = experts_copy + "/expert-01/experiment_cfg/metadata.json";
  nlohmann::ordered_json doc = nlohmann::ordered_json::parse(slurp(meta));
  auto& action = doc["new_embodiment"]["statistics"]["action"];
  const std::string key = action.begin().key();
  action[key]["q99"][1] = action[key]["q99"][1].get<double>() + 0.25;
  write_file(meta, doc.dump(4));
  const std::string dst = scratch_ / "refused";
  std::string out, err;
  EXPECT_EQ(run_cli("static --method wa --base " + q(base()) + " --experts-dir " + q(experts_copy) + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("expert-01"), std::string::npos) << err;
  EXPECT_NE(err.find("new_embodiment.statistics.action." + key + ".q99"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));
  EXPECT_TRUE(staging_leftovers(dst).empty());
  // Adapter output (no base) compares with the first expert's file and refuses too.
  EXPECT_EQ(run_cli("static --method wa --format adapter --experts-dir " + q(experts_copy) + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("expert-01"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));
  EXPECT_TRUE(staging_leftovers(dst).empty());
}

struct FrozenBank {
  std::string base, experts;
  Eigen::MatrixXd w0, a, b;  // the frozen tensor and the offending expert's factors
};

// Base with a GR00T action-encoder weight and one ordinary layer; expert e1 puts a LoRA on
// the action encoder (module action_head.action_encoder.W1, tensor ...W1.weight).
FrozenBank write_gr00t_frozen_bank(const TempDir& dir) {
  FrozenBank fb;
  BaseSpec spec;
  spec.sharded = false;
  spec.metadata = tiny_metadata();
  fb.w0 = random_matrix(6, 4, 11);
  spec.weights["action_head.action_encoder.W1.weight"] = fb.w0;
  spec.weights["action_head.model.transformer_blocks.0.attn1.to_k.weight"] = random_matrix(5, 4, 12);
  fb.base = write_base(dir / "base", spec);
  fb.experts = dir / "experts";
  ExpertSpec good{"good", lora_config(2, 2, {"action_head.model.transformer_blocks.0.attn1.to_k"}), {}, tiny_metadata()};
  good.factors["action_head.model.transformer_blocks.0.attn1.to_k"] = {random_matrix(2, 4, 13), random_matrix(5, 2, 14)};
  ExpertSpec bad{"sneaky", lora_config(2, 2, {"action_head.action_encoder.W1"}), {}, tiny_metadata()};
  fb.a = random_matrix(2, 4, 15);
  fb.b = random_matrix(6, 2, 16);
  bad.factors["action_head.action_encoder.W1"] = {fb.a, fb.b};
  write_expert(fb.experts, good);
  write_expert(fb.experts, bad);
  return fb;
}

TEST_F(CliE2E, LoraOnFrozenGr00tTensorIsRefused) {
  const FrozenBank fb = write_gr00t_frozen_bank(scratch_);
  const std::string dst = scratch_ / "out";
  std::string out, err;
  EXPECT_EQ(run_cli("static --method wa --interface gr00t-n1.5 --base " + q(fb.base) + " --experts-dir " + q(fb.experts) + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("sneaky"), std::string::npos) << err;
  EXPECT_NE(err.find("action_head.action_encoder.W1"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));
  EXPECT_TRUE(staging_leftovers(dst).empty());
  // The same with --interface auto (the base carries GR00T metadata) and for adapter output.
  EXPECT_EQ(run_cli("static --method wa --base " + q(fb.base) + " --experts-dir " + q(fb.experts) + " --out " + q(dst), &out, &err), 1);
  EXPECT_EQ(run_cli("static --method wa --format adapter --experts-dir " + q(fb.experts) + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("sneaky"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));

  // inspect shows the expert's frozen-interface status.
  ASSERT_EQ(run_cli("inspect --json --interface gr00t-n1.5 " + q(fb.experts + "/sneaky"), &out, &err), 0) << err;
  const nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["interface"]["modules_on_frozen_tensors"], (nlohmann::json{"action_head.action_encoder.W1"}));
  ASSERT_EQ(run_cli("inspect --json --interface gr00t-n1.5 " + q(fb.experts + "/good"), &out, &err), 0) << err;
  EXPECT_TRUE(nlohmann::json::parse(out)["interface"]["modules_on_frozen_tensors"].empty());
}

TEST_F(CliE2E, LoraOnTensorFrozenByUserProfileIsRefused) {
  BaseSpec spec;
  spec.weights["frozen.proj.weight"] = random_matrix(4, 3, 21);
  spec.weights["layer.weight"] = random_matrix(4, 3, 22);
  const std::string base_dir = write_base(scratch_ / "base", spec);
  ExpertSpec e{"touchy", lora_config(1, 1, {"layer", "frozen.proj"}), {}, ""};
  e.factors["layer"] = {random_matrix(1, 3, 23), random_matrix(4, 1, 24)};
  e.factors["frozen.proj"] = {random_matrix(1, 3, 25), random_matrix(4, 1, 26)};
  write_expert(scratch_ / "experts", e);
  const std::string profile = scratch_ / "profile.json";
  write_file(profile, std::string(R"({"name": "my-vla", "frozen_tensors": ["frozen.*"]})"));
  const std::string dst = scratch_ / "out";
  std::string out, err;
  EXPECT_EQ(run_cli("static --method wa --interface " + q(profile) + " --base " + q(base_dir) + " --experts-dir " + q(scratch_ / "experts") + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("touchy"), std::string::npos) << err;
  EXPECT_NE(err.find("frozen.proj"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));
  EXPECT_TRUE(staging_leftovers(dst).empty());
  // Without the profile the same merge goes through.
  EXPECT_EQ(run_cli("static --method wa --interface none --base " + q(base_dir) + " --experts-dir " + q(scratch_ / "experts") + " --out " + q(dst), &out, &err), 0) << err;
}

TEST_F(CliE2E, AllowInterfaceChangesSucceedsButVerifyFails) {
  const FrozenBank fb = write_gr00t_frozen_bank(scratch_);
  const std::string dst = scratch_ / "out";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method wa --interface gr00t-n1.5 --allow-interface-changes --base " + q(fb.base) + " --experts-dir " + q(fb.experts) + " --out " + q(dst), &out, &err), 0) << err;
  EXPECT_NE(err.find("WARNING"), std::string::npos) << err;
  // The frozen tensor did change, to W0 + (1/2)(alpha/r) B A (WA over two experts, scale 1).
  const Checkpoint o = Checkpoint::open(dst);
  auto f32 = [](const Eigen::MatrixXd& m) { return Eigen::MatrixXd(m.cast<float>().cast<double>()); };
  const Eigen::MatrixXd want = f32(fb.w0) + 0.5 * f32(fb.b) * f32(fb.a);
  EXPECT_LT((tensor_of(o, "action_head.action_encoder.W1.weight") - want).cwiseAbs().maxCoeff(), 1e-6 * want.cwiseAbs().maxCoeff());
  const nlohmann::json m = load_json(dst + "/pwmerge.json");
  EXPECT_EQ(m["interface"]["checks"], "disabled");
  EXPECT_FALSE(m["interface"]["verified"].get<bool>());
  EXPECT_EQ(run_cli("verify --base " + q(fb.base) + " " + q(dst), &out, &err), 3);
  EXPECT_NE(err.find("action_head.action_encoder.W1.weight"), std::string::npos) << err;
  EXPECT_NE(err.find("allow-interface-changes"), std::string::npos) << err;
}

// ---------------------------------------------------------------------------------------------
// verify detects tampering

TEST_F(CliE2E, VerifyDetectsAFlippedByteInAMergedShard) {
  const std::string copy = copy_of_wa_output();
  std::string out, err;
  ASSERT_EQ(run_cli("verify --base " + q(base()) + " " + q(copy), &out, &err), 0) << err;
  const std::string shard = copy + "/" + shard_file_name(1, 3);
  {
    std::fstream f(shard, std::ios::in | std::ios::out | std::ios::binary);
    f.seekg(static_cast<std::streamoff>(fs::file_size(shard) / 2));
    char c = 0;
    f.read(&c, 1);
    c = static_cast<char>(c ^ 0x01);
    f.seekp(static_cast<std::streamoff>(fs::file_size(shard) / 2));
    f.write(&c, 1);
  }
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(copy), &out, &err), 3);
  EXPECT_NE(err.find(shard_file_name(1, 3)), std::string::npos) << err;
}

TEST_F(CliE2E, VerifyDetectsAChangedFrozenTensorEvenWithAPatchedManifest) {
  const std::string copy = copy_of_wa_output();
  const std::string name = shard_file_name(3, 3);
  const std::string victim = "action_head.action_encoder.W1.W";
  {
    // Rewrite shard 3 with one element of the frozen tensor changed.
    const SafetensorsFile shard = SafetensorsFile::from_bytes(read_file(copy + "/" + name), name);
    ASSERT_NE(shard.find(victim), nullptr);
    std::vector<NamedTensor> tensors;
    for (const auto& t : shard.tensors()) {
      const auto d = shard.data(t);
      NamedTensor nt{t.name, t.dtype, t.shape, std::vector<std::byte>(d.begin(), d.end())};
      if (t.name == victim) nt.bytes[1] ^= std::byte{0x40};
      tensors.push_back(std::move(nt));
    }
    fs::remove(copy + "/" + name);
    write_safetensors(copy + "/" + name, tensors);
  }
  // Make the manifest agree with the new file, so only the frozen-tensor proof can catch it.
  nlohmann::ordered_json manifest = nlohmann::ordered_json::parse(slurp(copy + "/pwmerge.json"));
  for (auto& f : manifest["outputs"])
    if (f["path"] == name) {
      f["bytes"] = fs::file_size(copy + "/" + name);
      f["sha256"] = sha256_file(copy + "/" + name);
    }
  write_file(copy + "/pwmerge.json", manifest.dump(2) + "\n");
  std::string out, err;
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(copy), &out, &err), 3);
  EXPECT_NE(err.find("frozen tensor " + victim), std::string::npos) << err;
  EXPECT_EQ(err.find("does not match its sha256"), std::string::npos) << err;
}

TEST_F(CliE2E, VerifyDetectsAChangedFrozenFileEvenWithAPatchedManifest) {
  const std::string copy = copy_of_wa_output();
  const std::string rel = "experiment_cfg/metadata.json";
  write_file(copy + "/" + rel, slurp(copy + "/" + rel) + "\n");
  nlohmann::ordered_json manifest = nlohmann::ordered_json::parse(slurp(copy + "/pwmerge.json"));
  for (auto& f : manifest["outputs"])
    if (f["path"] == rel) {
      f["bytes"] = fs::file_size(copy + "/" + rel);
      f["sha256"] = sha256_file(copy + "/" + rel);
    }
  write_file(copy + "/pwmerge.json", manifest.dump(2) + "\n");
  std::string out, err;
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(copy), &out, &err), 3);
  EXPECT_NE(err.find("frozen file " + rel), std::string::npos) << err;
}

TEST_F(CliE2E, VerifyDetectsAMissingManifest) {
  const std::string copy = copy_of_wa_output();
  fs::remove(copy + "/pwmerge.json");
  std::string out, err;
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(copy), &out, &err), 3);
  EXPECT_NE(err.find("pwmerge.json"), std::string::npos) << err;
}

TEST_F(CliE2E, VerifyDetectsAnUnlistedFile) {
  const std::string copy = copy_of_wa_output();
  write_file(copy + "/extra.bin", std::string("surprise"));
  std::string out, err;
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(copy), &out, &err), 3);
  EXPECT_NE(err.find("extra.bin"), std::string::npos) << err;
}

TEST_F(CliE2E, VerifyDetectsAMissingOutputFile) {
  const std::string copy = copy_of_wa_output();
  fs::remove(copy + "/config.json");
  std::string out, err;
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(copy), &out, &err), 3);
  EXPECT_NE(err.find("config.json"), std::string::npos) << err;
}

TEST_F(CliE2E, VerifyDetectsTheWrongBase) {
  const std::string other = scratch_ / "other-base";
  fs::copy(base(), other, fs::copy_options::recursive);
  write_file(other + "/config.json", slurp(other + "/config.json") + " ");
  std::string out, err;
  EXPECT_EQ(run_cli("verify --base " + q(other) + " " + q(wa_output()), &out, &err), 3);
  EXPECT_NE(err.find("config.json"), std::string::npos) << err;
}

// ---------------------------------------------------------------------------------------------
// Usage errors (exit 2, the flag named, nothing written)

TEST_F(CliE2E, UsageErrorsExit2AndNameTheFlag) {
  const std::string dst = scratch_ / "never";
  struct Case {
    std::string args, flag;
  };
  const std::vector<Case> cases = {
      {static_cmd("--method average", dst), "--method"},
      {static_cmd("--method wa --weights 1,2,x", dst), "--weights"},
      {"static --method wa --format checkpoint --experts-dir " + q(experts_dir()) + " --out " + q(dst), "--base"},
      {"static --method wa --base " + q(base()) + " --expert " + q(expert(0)) + " --experts-dir " + q(experts_dir()) + " --out " + q(dst), "--experts-dir"},
      {static_cmd("--method wa --lambda abc", dst), "--lambda"},
      {static_cmd("--method wa --format checkpoint --out-rank 4", dst), "--out-rank"},
      {"static --method wa --base " + q(base()), "--out"},
  };
  for (const auto& c : cases) {
    std::string out, err;
    EXPECT_EQ(run_cli(c.args, &out, &err), 2) << c.args << "\n" << err;
    EXPECT_NE(err.find(c.flag), std::string::npos) << c.args << "\nstderr: " << err;
    EXPECT_FALSE(fs::exists(dst)) << c.args;
  }
}

TEST_F(CliE2E, WrongNumberOfWeightsNamesTheWeightsFlag) {
  const std::string dst = scratch_ / "never";
  std::string out, err;
  EXPECT_EQ(run_cli(static_cmd("--method wa --weights 1,2", dst), &out, &err), 2) << err;
  // The message says what is wrong (2 values for 3 experts) and names the flag the user typed.
  EXPECT_NE(err.find("3"), std::string::npos) << err;
  EXPECT_NE(err.find("--weights"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));
}

// ---------------------------------------------------------------------------------------------
// Bad data (exit 1, one line naming the file, nothing written)

TEST_F(CliE2E, TruncatedAdapterFileIsADataError) {
  const std::string experts_copy = copy_of_experts();
  const std::string file = experts_copy + "/expert-02/adapter_model.safetensors";
  fs::resize_file(file, fs::file_size(file) / 2);
  const std::string dst = scratch_ / "out";
  std::string out, err;
  EXPECT_EQ(run_cli("static --method wa --base " + q(base()) + " --experts-dir " + q(experts_copy) + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("expert-02/adapter_model.safetensors"), std::string::npos) << err;
  EXPECT_EQ(non_empty_lines(err), 1u) << err;
  EXPECT_FALSE(fs::exists(dst));
  EXPECT_TRUE(staging_leftovers(dst).empty());
}

TEST_F(CliE2E, BaseShapeMismatchIsADataError) {
  BaseSpec spec;
  spec.sharded = false;
  spec.weights["layer.weight"] = random_matrix(6, 5, 31);
  const std::string base_dir = write_base(scratch_ / "base", spec);
  ExpertSpec e{"misfit", lora_config(2, 2, {"layer"}), {}, ""};
  e.factors["layer"] = {random_matrix(2, 4, 32), random_matrix(6, 2, 33)};  // in = 4, base has 5
  write_expert(scratch_ / "experts", e);
  const std::string dst = scratch_ / "out";
  std::string out, err;
  EXPECT_EQ(run_cli("static --method wa --base " + q(base_dir) + " --experts-dir " + q(scratch_ / "experts") + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("misfit"), std::string::npos) << err;
  EXPECT_NE(err.find("layer.weight"), std::string::npos) << err;
  EXPECT_EQ(non_empty_lines(err), 1u) << err;
  EXPECT_FALSE(fs::exists(dst));
  EXPECT_TRUE(staging_leftovers(dst).empty());
}

// ---------------------------------------------------------------------------------------------
// inspect

TEST_F(CliE2E, InspectBaseExpertAndMergedOutput) {
  const nlohmann::json index = load_json(base() + "/model.safetensors.index.json");
  std::size_t frozen = 0;
  for (const auto& [name, shard] : index["weight_map"].items()) frozen += is_gr00t_frozen(name);
  std::string out, err;

  ASSERT_EQ(run_cli("inspect --json " + q(base()), &out, &err), 0) << err;
  nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["kind"], "checkpoint");
  EXPECT_TRUE(j["sharded"].get<bool>());
  EXPECT_EQ(j["shards"].size(), 3u);
  EXPECT_EQ(j["tensors"]["tensor_count"].get<std::size_t>(), index["weight_map"].size());
  EXPECT_EQ(j["tensors"]["frozen_tensors"].size(), frozen);
  EXPECT_EQ(j["interface"]["profile"], "gr00t-n1.5");
  EXPECT_FALSE(j.contains("merged_by_pwmerge"));
  std::uint64_t data = 0;
  for (int s = 1; s <= 3; ++s) {
    const SafetensorsFile shard = SafetensorsFile::open(base() + "/" + shard_file_name(s, 3));
    for (const auto& t : shard.tensors()) data += t.byte_size();
  }
  EXPECT_EQ(j["tensors"]["data_bytes"].get<std::uint64_t>(), data);

  ASSERT_EQ(run_cli("inspect --json " + q(expert(1)), &out, &err), 0) << err;
  j = nlohmann::json::parse(out);
  const nlohmann::json config = load_json(expert(1) + "/adapter_config.json");
  EXPECT_EQ(j["kind"], "adapter");
  EXPECT_EQ(j["name"], "expert-01");
  EXPECT_EQ(j["module_count"].get<std::size_t>(), kModules);
  EXPECT_EQ(j["ranks"], (nlohmann::json{{"8", kModules}}));
  EXPECT_EQ(j["r"].get<int>(), config["r"].get<int>());
  EXPECT_DOUBLE_EQ(j["lora_alpha"].get<double>(), config["lora_alpha"].get<double>());
  EXPECT_EQ(j["tensors"]["tensor_count"].get<std::size_t>(), 2 * kModules);
  EXPECT_TRUE(j["mergeable"].get<bool>());
  EXPECT_TRUE(j["interface"]["modules_on_frozen_tensors"].empty());
  std::vector<std::string> names;
  for (const auto& m : j["modules"]) {
    names.push_back(m["module"].get<std::string>());
    EXPECT_DOUBLE_EQ(m["scale"].get<double>(), config["lora_alpha"].get<double>() / config["r"].get<double>());
    EXPECT_EQ(m["rank"].get<int>(), 8);
  }
  std::sort(names.begin(), names.end());
  EXPECT_EQ(names, expected_modules());

  ASSERT_EQ(run_cli("inspect --json " + q(wa_output()), &out, &err), 0) << err;
  j = nlohmann::json::parse(out);
  EXPECT_EQ(j["kind"], "checkpoint");
  EXPECT_EQ(j["tensors"]["tensor_count"].get<std::size_t>(), index["weight_map"].size());
  EXPECT_EQ(j["tensors"]["frozen_tensors"].size(), frozen);
  ASSERT_TRUE(j.contains("merged_by_pwmerge"));
  EXPECT_EQ(j["merged_by_pwmerge"]["merge"]["method"], "wa");
  EXPECT_TRUE(j["merged_by_pwmerge"]["interface_verified"].get<bool>());

  // Human-readable form works too and names the module count.
  ASSERT_EQ(run_cli("inspect " + q(expert(0)), &out, &err), 0) << err;
  EXPECT_NE(out.find("adapted modules: 120"), std::string::npos) << out;
  EXPECT_NE(out.find("untouched"), std::string::npos) << out;
}

TEST_F(CliE2E, InspectMergedAdapter) {
  const std::string out_dir = scratch_ / "adapter";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method wa --format adapter --experts-dir " + q(experts_dir()) + " --out " + q(out_dir), &out, &err), 0) << err;
  ASSERT_EQ(run_cli("inspect --json " + q(out_dir), &out, &err), 0) << err;
  const nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["kind"], "adapter");
  EXPECT_EQ(j["module_count"].get<std::size_t>(), kModules);
  EXPECT_EQ(j["ranks"], (nlohmann::json{{std::to_string(kExperts * 8), kModules}}));
  for (const auto& m : j["modules"]) EXPECT_DOUBLE_EQ(m["scale"].get<double>(), 1.0);
  EXPECT_EQ(j["interface"]["profile"], "gr00t-n1.5");
  EXPECT_TRUE(j["interface"]["modules_on_frozen_tensors"].empty());
}

// ---------------------------------------------------------------------------------------------
// Inputs: expert order, symbolic links, other synth layouts

TEST_F(CliE2E, RepeatedExpertFlagsKeepTheirOrderForWeights) {
  // --expert in the order e2, e0 with weights 1,3: c(e2) = 1/4, c(e0) = 3/4, e1 absent.
  const std::string out_dir = scratch_ / "order";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method wa --weights 1,3 --base " + q(base()) + " --expert " + q(expert(2)) + " --expert " + q(expert(0)) +
                        " --out " + q(out_dir) + " --json", &out, &err), 0) << err;
  const nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["parameters"]["experts"], (nlohmann::json{"expert-02", "expert-00"}));
  expect_bf16_fold(base(), out_dir, experts(), {0.75, 0.0, 0.25});
}

TEST_F(CliE2E, ExpertsDirFollowsSymbolicLinksInNameOrder) {
  // b-link -> expert-00, a-link -> expert-02: name order is a-link, b-link.
  const std::string dir = scratch_ / "links";
  fs::create_directories(dir);
  fs::create_directory_symlink(expert(0), dir + "/b-link");
  fs::create_directory_symlink(expert(2), dir + "/a-link");
  const std::string out_dir = scratch_ / "out";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method ta --weights 2,1 --base " + q(base()) + " --experts-dir " + q(dir) + " --out " + q(out_dir) + " --json", &out, &err), 0) << err;
  const nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["parameters"]["experts"], (nlohmann::json{"a-link", "b-link"}));
  expect_bf16_fold(base(), out_dir, experts(), {1.0, 0.0, 2.0});
}

TEST_F(CliE2E, LambdaZeroReproducesTheBaseShardsByteForByte) {
  // W0 + 0 * dW, decoded from bf16 and re-encoded to bf16, is W0 exactly, in the same layout.
  const std::string out_dir = scratch_ / "zero";
  std::string out, err;
  ASSERT_EQ(run_cli(static_cmd("--method wa --lambda 0", out_dir), &out, &err), 0) << err;
  for (const auto& f : files_below(base()))
    if (f != "experiment_cfg/metadata.json") {
      EXPECT_EQ(read_file(out_dir + "/" + f), read_file(base() + "/" + f)) << f;
    }
}

TEST_F(CliE2E, ExpertsDirIgnoresFilesAndDuplicateNamesAreRefused) {
  const std::string dir = scratch_ / "mixed";
  fs::create_directories(dir);
  fs::create_directory_symlink(expert(1), dir + "/only");
  write_file(dir + "/README.md", std::string("notes\n"));
  const std::string out_dir = scratch_ / "out";
  std::string out, err;
  ASSERT_EQ(run_cli("static --method wa --base " + q(base()) + " --experts-dir " + q(dir) + " --out " + q(out_dir) + " --json", &out, &err), 0) << err;
  EXPECT_EQ(nlohmann::json::parse(out)["parameters"]["experts"], (nlohmann::json{"only"}));
  expect_bf16_fold(base(), out_dir, experts(), {0.0, 1.0, 0.0});
  // Two experts with the same folder name cannot be told apart in reports: refused.
  const std::string dup = scratch_ / "dup";
  fs::create_directories(dup);
  fs::create_directory_symlink(expert(0), dup + "/expert-01");
  const std::string dst = scratch_ / "never";
  EXPECT_EQ(run_cli("static --method wa --base " + q(base()) + " --expert " + q(expert(1)) + " --expert " + q(dup + "/expert-01") + " --out " + q(dst), &out, &err), 2);
  EXPECT_NE(err.find("expert-01"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));
}

TEST_F(CliE2E, QkvLayoutWithF32BaseMergesSixtyModules) {
  const std::string bank_dir = scratch_ / "qkv";
  std::string out, err;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --layout qkv --rank 4 --alpha 8 --base-dtype f32 --seed 7 --out " + q(bank_dir), &out, &err), 0) << err;
  const std::string out_dir = scratch_ / "qkv-out";
  ASSERT_EQ(run_cli("static --method wa --base " + q(bank_dir + "/base") + " --experts-dir " + q(bank_dir + "/experts") + " --out " + q(out_dir) + " --json", &out, &err), 0) << err;
  EXPECT_EQ(nlohmann::json::parse(out)["outputs"]["merged_tensors"].get<std::size_t>(), 60u);
  const std::vector<ExpertFiles> ex = {open_expert(bank_dir + "/experts/expert-00"), open_expert(bank_dir + "/experts/expert-01")};
  EXPECT_DOUBLE_EQ(ex[0].scale, 2.0);
  const Checkpoint b = Checkpoint::open(bank_dir + "/base");
  const Checkpoint o = Checkpoint::open(out_dir);
  std::size_t checked = 0;
  for (const auto& module : expected_modules()) {
    const bool qkv = module.find("attn1.to_q") != std::string::npos || module.find("attn1.to_k") != std::string::npos ||
                     module.find("attn1.to_v") != std::string::npos;
    const std::string name = module + ".weight";
    if (!qkv) {
      EXPECT_TRUE(same_bytes(b, o, name)) << name;
      continue;
    }
    ASSERT_EQ(o.find(name)->tensor->dtype, Dtype::kF32);
    ASSERT_EQ(ex[0].weights.find("base_model.model." + module + ".lora_A.weight")->shape[0], 4u);
    const Eigen::MatrixXd expected = tensor_of(b, name) + combined_update(ex, module, {0.5, 0.5});
    EXPECT_LT((tensor_of(o, name) - expected).cwiseAbs().maxCoeff(), 1e-6 * expected.cwiseAbs().maxCoeff()) << name;
    ++checked;
  }
  EXPECT_EQ(checked, 60u);
  EXPECT_EQ(run_cli("verify --base " + q(bank_dir + "/base") + " " + q(out_dir), &out, &err), 0) << err;
}

TEST_F(CliE2E, SynthIsDeterministicForASeed) {
  std::string out, err;
  const std::string a = scratch_ / "a", b = scratch_ / "b", c = scratch_ / "c";
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --seed 5 --out " + q(a), &out, &err), 0) << err;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --seed 5 --out " + q(b), &out, &err), 0) << err;
  ASSERT_EQ(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --seed 6 --out " + q(c), &out, &err), 0) << err;
  const auto files = files_below(a);
  ASSERT_EQ(files_below(b), files);
  for (const auto& f : files) EXPECT_EQ(read_file(b + "/" + f), read_file(a + "/" + f)) << f;
  EXPECT_NE(read_file(c + "/experts/expert-00/adapter_model.safetensors"), read_file(a + "/experts/expert-00/adapter_model.safetensors"));
  // An existing synth destination is refused without --force, like static.
  EXPECT_NE(run_cli("synth --profile gr00t-n1.5-tiny --experts 2 --seed 6 --out " + q(a), &out, &err), 0);
  EXPECT_EQ(read_file(a + "/experts/expert-00/adapter_model.safetensors"), read_file(b + "/experts/expert-00/adapter_model.safetensors"));
}

// ---------------------------------------------------------------------------------------------
// More destination and verify cases

TEST_F(CliE2E, FailedMergeWithForceKeepsTheExistingDestination) {
  const std::string dst = copy_of_wa_output();
  const std::string experts_copy = copy_of_experts();
  fs::resize_file(experts_copy + "/expert-01/adapter_model.safetensors", 100);
  std::string out, err;
  EXPECT_EQ(run_cli("static --method wa --force --base " + q(base()) + " --experts-dir " + q(experts_copy) + " --out " + q(dst), &out, &err), 1);
  const auto files = files_below(wa_output());
  ASSERT_EQ(files_below(dst), files);
  for (const auto& f : files) EXPECT_EQ(read_file(dst + "/" + f), read_file(wa_output() + "/" + f)) << f;
  EXPECT_TRUE(staging_leftovers(dst).empty());
}

TEST_F(CliE2E, OutputFolderPermissionsFollowTheUmask) {
  // A merged checkpoint is read by other processes (runtimes, uploaders, other users): its
  // top folder should get the same mode as any folder this process creates, not mkdtemp's 0700.
  const std::string probe = scratch_ / "probe";
  fs::create_directory(probe);
  const std::string dst = scratch_ / "out";
  std::string out, err;
  ASSERT_EQ(run_cli(static_cmd("--method wa", dst), &out, &err), 0) << err;
  EXPECT_EQ(static_cast<unsigned>(fs::status(dst).permissions()), static_cast<unsigned>(fs::status(probe).permissions()))
      << "output folder mode differs from a freshly created folder's";
  EXPECT_EQ(static_cast<unsigned>(fs::status(dst + "/experiment_cfg").permissions()),
            static_cast<unsigned>(fs::status(probe).permissions()));
}

TEST_F(CliE2E, AdapterMergedWithABaseVerifies) {
  const std::string out_dir = scratch_ / "adapter";
  std::string out, err;
  ASSERT_EQ(run_cli(static_cmd("--method wa --format adapter", out_dir), &out, &err), 0) << err;
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(out_dir), &out, &err), 0) << err;
  write_file(out_dir + "/adapter_config.json", slurp(out_dir + "/adapter_config.json") + " ");
  EXPECT_EQ(run_cli("verify --base " + q(base()) + " " + q(out_dir), &out, &err), 3);
  EXPECT_NE(err.find("adapter_config.json"), std::string::npos) << err;
}

TEST_F(CliE2E, MissingInputFoldersAreDataErrors) {
  const std::string dst = scratch_ / "out";
  std::string out, err;
  EXPECT_EQ(run_cli("static --method wa --base " + q(scratch_ / "no-base") + " --experts-dir " + q(experts_dir()) + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("no-base"), std::string::npos) << err;
  EXPECT_EQ(non_empty_lines(err), 1u) << err;
  EXPECT_EQ(run_cli("static --method wa --base " + q(base()) + " --experts-dir " + q(scratch_ / "no-experts") + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("no-experts"), std::string::npos) << err;
  EXPECT_EQ(run_cli("static --method wa --base " + q(base()) + " --expert " + q(scratch_ / "no-expert") + " --out " + q(dst), &out, &err), 1);
  EXPECT_NE(err.find("no-expert"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dst));
}

TEST_F(CliE2E, InspectSingleSafetensorsFile) {
  std::string out, err;
  const std::string file = base() + "/" + shard_file_name(3, 3);
  ASSERT_EQ(run_cli("inspect " + q(file), &out, &err), 0) << err;
  const nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["kind"], "safetensors");
  EXPECT_EQ(j["metadata"]["format"], "pt");
  const SafetensorsFile shard = SafetensorsFile::open(file);
  EXPECT_EQ(j["tensors"]["tensor_count"].get<std::size_t>(), shard.tensors().size());
}

}  // namespace
}  // namespace pwmerge::test

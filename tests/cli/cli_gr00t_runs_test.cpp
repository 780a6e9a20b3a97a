// Expert banks laid out as Isaac-GR00T's LoRA fine-tuning leaves them, end to end.
//
// What the real files look like, and where it was read:
//  * Isaac-GR00T gr00t/experiment/runner.py (TrainRunner) writes experiment_cfg/metadata.json
//    with only the fine-tuning dataset's embodiment tag (json.dump indent 4), and its
//    CheckpointFormatCallback copies experiment_cfg/ into every checkpoint-<step>/; the adapter
//    is saved in each checkpoint and at the run folder's root, beside trainer_state.json.
//  * The base checkpoint's metadata lists the pre-training embodiments only (no
//    new_embodiment); gr00t/model/policy.py reads <model_path>/experiment_cfg/metadata.json and
//    raises when the requested tag is missing.
//  * PEFT 0.17 src/peft/config.py writes adapter_config.json with every LoraConfig field, sorted,
//    indent 2; tuners_utils.py shortens a target list of 20 or more names to suffixes.
// `pwmerge synth` writes that layout; these tests merge it with every method and with `route`,
// from run folders and from checkpoint-<step> folders, and check every refusal path.
#include "util/test_util.h"

#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/formats/sha256.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <set>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

constexpr const char* kMeta = "experiment_cfg/metadata.json";

std::vector<std::string> names_below(const std::string& folder) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(folder))
    if (!e.is_directory()) out.push_back(e.path().lexically_relative(folder).generic_string());
  std::sort(out.begin(), out.end());
  return out;
}

class Gr00tRuns : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    ASSERT_EQ(run_cli("synth --experts 3 --seed 3 --contexts 6 --calib 16 --out " + bank()), 0);
  }
  static void TearDownTestSuite() { dir_.reset(); }
  static std::string bank() { return *dir_ / "bank"; }
  static std::string base() { return bank() + "/base"; }
  static std::string experts() { return bank() + "/experts"; }
  static std::string run(int t) { return experts() + "/expert-0" + std::to_string(t); }
  // A copy of the bank's experts to alter (the shared bank stays as synth wrote it).
  std::string copy_experts() {
    const std::string dst = scratch_ / "experts";
    fs::copy(experts(), dst, fs::copy_options::recursive);
    return dst;
  }
  // Runs a command that must be refused: exit 1, nothing at `out`, no staging left beside it.
  void expect_refused(const std::string& args, const std::string& out, const std::vector<std::string>& needles) {
    std::string err;
    EXPECT_EQ(run_cli(args, nullptr, &err), 1) << err;
    for (const auto& n : needles) EXPECT_NE(err.find(n), std::string::npos) << "missing '" << n << "' in: " << err;
    EXPECT_FALSE(fs::exists(out));
    for (const auto& e : fs::directory_iterator(fs::path(out).parent_path()))
      EXPECT_EQ(e.path().filename().string().find(".pwmerge"), std::string::npos) << e.path();
  }
  static std::unique_ptr<TempDir> dir_;
  TempDir scratch_;
};
std::unique_ptr<TempDir> Gr00tRuns::dir_;

TEST_F(Gr00tRuns, SynthNamesBanksOfMoreThanAHundredExpertsInIndexOrder) {
  // 101 experts: three digits, so the names (and --experts-dir's sorted listing) keep index order;
  // up to 100 the names stay expert-00 .. expert-99.
  ASSERT_EQ(run_cli("synth --experts 101 --layout qkv --out " + (scratch_ / "wide")), 0);
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(scratch_ / "wide/experts")) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  ASSERT_EQ(names.size(), 101u);
  EXPECT_EQ(names.front(), "expert-000");
  EXPECT_EQ(names[7], "expert-007");
  EXPECT_EQ(names.back(), "expert-100");
  std::string err;
  EXPECT_EQ(run_cli("synth --experts 257 --out " + (scratch_ / "too-wide"), nullptr, &err), 2);
  EXPECT_NE(err.find("--experts"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(scratch_ / "too-wide"));
}

TEST_F(Gr00tRuns, SynthWritesTheTrainersRunFolders) {
  for (int t = 0; t < 3; ++t)
    EXPECT_EQ(names_below(run(t)),
              (std::vector<std::string>{"README.md", "adapter_config.json", "adapter_model.safetensors", "checkpoint-2000/README.md",
                                        "checkpoint-2000/adapter_config.json", "checkpoint-2000/adapter_model.safetensors",
                                        "checkpoint-2000/experiment_cfg/metadata.json", "checkpoint-2000/trainer_state.json",
                                        "experiment_cfg/metadata.json", "trainer_state.json"}));
  // The checkpoint holds the same adapter as the root (saved at the last step).
  EXPECT_EQ(read_file(run(0) + "/adapter_model.safetensors"), read_file(run(0) + "/checkpoint-2000/adapter_model.safetensors"));
  // PEFT 0.17's field set, target_modules shortened (all-linear: the paper's 120 modules).
  const Json config = read_json_file(run(0) + "/adapter_config.json");
  for (const char* field : {"alpha_pattern", "auto_mapping", "base_model_name_or_path", "bias", "corda_config", "eva_config",
                            "exclude_modules", "fan_in_fan_out", "inference_mode", "init_lora_weights", "layer_replication",
                            "layers_pattern", "layers_to_transform", "loftq_config", "lora_alpha", "lora_bias", "lora_dropout",
                            "megatron_config", "megatron_core", "modules_to_save", "peft_type", "qalora_group_size", "r",
                            "rank_pattern", "revision", "target_modules", "target_parameters", "task_type",
                            "trainable_token_indices", "use_dora", "use_qalora", "use_rslora"})
    EXPECT_TRUE(config.contains(field)) << field;
  EXPECT_EQ(config.size(), 32u);
  const auto targets = config["target_modules"].get<std::vector<std::string>>();
  EXPECT_EQ(std::set<std::string>(targets.begin(), targets.end()),
            (std::set<std::string>{"to_q", "to_k", "to_v", "to_out.0", "proj", "net.2"}));
  EXPECT_EQ(PeftAdapter::open(run(0)).modules().size(), 120u);
  // The public script's layout: 60 modules, stored as three suffixes.
  ASSERT_EQ(run_cli("synth --experts 1 --layout qkv --out " + (scratch_ / "qkv")), 0);
  const auto qkv = read_json_file(scratch_ / "qkv/experts/expert-00/adapter_config.json")["target_modules"].get<std::vector<std::string>>();
  EXPECT_EQ(std::set<std::string>(qkv.begin(), qkv.end()), (std::set<std::string>{"to_q", "to_k", "to_v"}));
  EXPECT_EQ(PeftAdapter::open(scratch_ / "qkv/experts/expert-00").modules().size(), 60u);
  // Base: pre-training embodiments only; experts: one shared new_embodiment file.
  EXPECT_EQ(read_gr00t_metadata(base() + "/" + kMeta).embodiment_tags, (std::vector<std::string>{"gr1", "oxe_droid", "agibot_genie1"}));
  for (int t = 0; t < 3; ++t) {
    EXPECT_EQ(read_gr00t_metadata(run(t) + "/" + kMeta).embodiment_tags, (std::vector<std::string>{"new_embodiment"}));
    EXPECT_EQ(read_file(run(t) + "/" + kMeta), read_file(run(0) + "/" + kMeta));
  }
  const Json meta = read_json_file(run(0) + "/" + kMeta);
  EXPECT_EQ(meta["new_embodiment"]["modalities"]["video"].size(), 2u);
  EXPECT_EQ(meta["new_embodiment"]["statistics"]["state"]["single_arm"]["q99"].size(), 7u);
}

TEST_F(Gr00tRuns, EveryStaticMethodMergesRunFoldersIntoAPolicyWithTheExpertsNormalization) {
  const std::string stats = scratch_ / "calib-stats.safetensors";
  ASSERT_EQ(run_cli("calib reduce --experts-dir " + experts() + " --raw " + bank() + "/calib.safetensors --out " + stats), 0);
  for (const std::string method : {"wa", "ta", "ties", "iso-c", "iso-cts", "tsv", "ssr"}) {
    const std::string out = scratch_ / ("out-" + method);
    const std::string extra = method == "ssr" ? " --calib " + stats : "";
    std::string err;
    ASSERT_EQ(run_cli("static --method " + method + extra + " --base " + base() + " --experts-dir " + experts() + " --out " + out, nullptr, &err), 0)
        << method << ": " << err;
    EXPECT_EQ(read_file(out + "/" + kMeta), read_file(run(0) + "/" + kMeta)) << method;
    EXPECT_EQ(read_gr00t_metadata(out + "/" + kMeta).embodiment_tags, (std::vector<std::string>{"new_embodiment"}));
    const Json m = read_json_file(out + "/pwmerge.json");
    ASSERT_EQ(m["interface"]["frozen_files"].size(), 1u);
    EXPECT_EQ(m["interface"]["frozen_files"][0]["source"], "experts");
    EXPECT_EQ(m["interface"]["frozen_files"][0]["sha256"], sha256_file(run(0) + "/" + kMeta));
    EXPECT_EQ(run_cli("verify --base " + base() + " " + out, nullptr, &err), 0) << method << ": " << err;
  }
}

TEST_F(Gr00tRuns, CheckpointFoldersAreNamedAfterTheirRunAndMergeLikeTheRunFolders) {
  std::string args_ckpt, args_run;
  for (int t = 0; t < 3; ++t) {
    args_ckpt += " --expert " + run(t) + "/checkpoint-2000";
    args_run += " --expert " + run(t);
  }
  std::string out, err;
  const std::string a = scratch_ / "from-checkpoints", b = scratch_ / "from-runs";
  ASSERT_EQ(run_cli("static --method ties --base " + base() + args_ckpt + " --out " + a + " --json", &out, &err), 0) << err;
  EXPECT_EQ(parse_json_strict(out, "static")["parameters"]["experts"],
            (Json{"expert-00-checkpoint-2000", "expert-01-checkpoint-2000", "expert-02-checkpoint-2000"}));
  ASSERT_EQ(run_cli("static --method ties --base " + base() + args_run + " --out " + b), 0);
  const Checkpoint merged = Checkpoint::open(a);
  for (const auto& shard : merged.shard_names()) EXPECT_EQ(read_file(a + "/" + shard), read_file(b + "/" + shard)) << shard;
  EXPECT_EQ(read_file(a + "/" + kMeta), read_file(b + "/" + kMeta));
  EXPECT_EQ(run_cli("verify --base " + base() + " " + a, nullptr, &err), 0) << err;
}

TEST_F(Gr00tRuns, RouteCompilesAnEpisodesPolicyWithTheExpertsNormalization) {
  const std::string out = scratch_ / "routed";
  std::string err;
  ASSERT_EQ(run_cli("route --experts-dir " + experts() + " --context " + bank() + "/contexts.safetensors --episode 1 --base " + base() +
                        " --out " + out,
                    nullptr, &err),
            0)
      << err;
  EXPECT_EQ(read_file(out + "/" + kMeta), read_file(run(0) + "/" + kMeta));
  EXPECT_EQ(run_cli("verify --base " + base() + " " + out, nullptr, &err), 0) << err;
  // Adapter output carries it too.
  const std::string adapter = scratch_ / "routed-adapter";
  ASSERT_EQ(run_cli("route --experts-dir " + experts() + " --context " + bank() + "/contexts.safetensors --episode 1 --format adapter --out " + adapter), 0);
  EXPECT_EQ(read_file(adapter + "/" + kMeta), read_file(run(0) + "/" + kMeta));
}

TEST_F(Gr00tRuns, ValueEqualMetadataWithOtherBytesIsAcceptedAndTheFirstExpertsBytesWritten) {
  const std::string dir = copy_experts();
  const Json doc = read_json_file(dir + "/expert-01/" + kMeta);
  write_file(dir + "/expert-01/" + kMeta, doc.dump(2) + "\n");  // re-indented, same values
  ASSERT_NE(read_file(dir + "/expert-01/" + kMeta), read_file(dir + "/expert-00/" + kMeta));
  const std::string out = scratch_ / "out";
  std::string err;
  ASSERT_EQ(run_cli("static --base " + base() + " --experts-dir " + dir + " --out " + out, nullptr, &err), 0) << err;
  EXPECT_EQ(read_file(out + "/" + kMeta), read_file(dir + "/expert-00/" + kMeta));
  EXPECT_EQ(run_cli("verify --base " + base() + " " + out, nullptr, &err), 0) << err;
}

TEST_F(Gr00tRuns, OtherStatisticsAreRefusedNamingBothExpertsAndTheStatistic) {
  const std::string dir = copy_experts();
  Json doc = read_json_file(dir + "/expert-02/" + kMeta);
  doc["new_embodiment"]["statistics"]["action"]["eef_delta"]["q99"][2] = 0.5;
  write_file(dir + "/expert-02/" + kMeta, doc.dump(4));
  const std::string out = scratch_ / "out";
  expect_refused("static --base " + base() + " --experts-dir " + dir + " --out " + out, out,
                 {"'expert-02'", "'expert-00'", "new_embodiment.statistics.action.eef_delta.q99[2]"});
  expect_refused("static --experts-dir " + dir + " --format adapter --out " + out, out, {"'expert-02'", "q99[2]"});
}

TEST_F(Gr00tRuns, AnExpertWithoutTheMetadataIsRefusedNamingIt) {
  const std::string dir = copy_experts();
  fs::remove(dir + "/expert-01/" + kMeta);
  const std::string out = scratch_ / "out";
  expect_refused("static --base " + base() + " --experts-dir " + dir + " --out " + out, out, {"'expert-01'", kMeta});
}

TEST_F(Gr00tRuns, WithoutExpertMetadataTheBasesIsKeptAndSaidSo) {
  const std::string dir = copy_experts();
  for (int t = 0; t < 3; ++t) fs::remove(dir + "/expert-0" + std::to_string(t) + "/" + kMeta);
  const std::string out = scratch_ / "out";
  std::string err;
  ASSERT_EQ(run_cli("static --base " + base() + " --experts-dir " + dir + " --out " + out, nullptr, &err), 0) << err;
  EXPECT_EQ(read_file(out + "/" + kMeta), read_file(base() + "/" + kMeta));
  EXPECT_EQ(read_json_file(out + "/pwmerge.json")["interface"]["frozen_files"][0]["source"], "base");
  EXPECT_EQ(run_cli("verify --base " + base() + " " + out, nullptr, &err), 0) << err;
}

TEST_F(Gr00tRuns, TheTaskSpecificInterfaceBankIsRefusedNamingTheTrainedTensor) {
  const std::string ts = scratch_ / "ts";
  ASSERT_EQ(run_cli("synth --experts 2 --interface task-specific --out " + ts), 0);
  // Each expert has its own statistics and saves its trained encoder/decoder (modules_to_save).
  EXPECT_NE(read_file(ts + "/experts/expert-00/" + kMeta), read_file(ts + "/experts/expert-01/" + kMeta));
  const Json config = read_json_file(ts + "/experts/expert-00/adapter_config.json");
  EXPECT_EQ(config["modules_to_save"], (Json{"action_encoder", "action_decoder"}));
  const std::string out = scratch_ / "out";
  expect_refused("static --base " + ts + "/base --experts-dir " + ts + "/experts --out " + out, out,
                 {"'expert-00'", "action_head.action_", "modules_to_save"});
  std::string text;
  ASSERT_EQ(run_cli("inspect " + ts + "/experts", &text), 0);
  EXPECT_NE(text.find("NOT shared"), std::string::npos) << text;
  // The statistics alone, without the trained layers, are refused too, naming a statistic.
  const std::string stats_only = scratch_ / "stats-only";
  fs::copy(experts(), stats_only, fs::copy_options::recursive);
  fs::copy_file(ts + "/experts/expert-01/" + kMeta, stats_only + "/expert-01/" + kMeta, fs::copy_options::overwrite_existing);
  expect_refused("static --base " + base() + " --experts-dir " + stats_only + " --out " + out, out,
                 {"'expert-01'", "new_embodiment.statistics."});
}

TEST_F(Gr00tRuns, InspectShowsTagsAndWhetherTheInterfaceIsShared) {
  std::string out;
  ASSERT_EQ(run_cli("inspect --json " + experts(), &out), 0);
  const Json bank_json = parse_json_strict(out, "inspect");
  EXPECT_EQ(bank_json["kind"], "bank");
  EXPECT_EQ(bank_json["experts"].size(), 3u);
  EXPECT_EQ(bank_json["experts"][0]["embodiment_tags"], (Json{"new_embodiment"}));
  EXPECT_EQ(bank_json["experts"][0]["checkpoints"], (Json{"checkpoint-2000"}));
  EXPECT_TRUE(bank_json["interface"]["shared"].get<bool>());
  ASSERT_EQ(run_cli("inspect --json " + run(1), &out), 0);
  EXPECT_EQ(parse_json_strict(out, "inspect")["embodiment_tags"], (Json{"new_embodiment"}));
  ASSERT_EQ(run_cli("inspect --json " + base(), &out), 0);
  EXPECT_EQ(parse_json_strict(out, "inspect")["embodiment_tags"], (Json{"gr1", "oxe_droid", "agibot_genie1"}));
  const std::string merged = scratch_ / "merged";
  ASSERT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + merged), 0);
  ASSERT_EQ(run_cli("inspect --json " + merged, &out), 0);
  const Json j = parse_json_strict(out, "inspect");
  EXPECT_EQ(j["embodiment_tags"], (Json{"new_embodiment"}));
  EXPECT_EQ(j["merged_by_pwmerge"]["frozen_file_sources"][kMeta], "experts");
}

TEST_F(Gr00tRuns, ExpertNamesAndFolders) {
  std::string out, err;
  const std::string merged = scratch_ / "named";
  ASSERT_EQ(run_cli("static --base " + base() + " --expert pick=" + run(0) + " --expert place=" + run(1) + " --out " + merged + " --json", &out, &err), 0)
      << err;
  EXPECT_EQ(parse_json_strict(out, "static")["parameters"]["experts"], (Json{"pick", "place"}));
  EXPECT_EQ(read_json_file(merged + "/pwmerge.json")["inputs"]["experts"][1]["name"], "place");
  // Two experts with one name: refused with the hint.
  const std::string dup = scratch_ / "dup";
  EXPECT_EQ(run_cli("static --base " + base() + " --expert a=" + run(0) + " --expert a=" + run(1) + " --out " + dup, nullptr, &err), 2);
  EXPECT_NE(err.find("NAME=DIR"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dup));
  // A name that is not safe in file and tensor names.
  EXPECT_EQ(run_cli("static --base " + base() + " --expert 'a b=" + run(0) + "' --out " + dup, nullptr, &err), 2);
  EXPECT_NE(err.find("not safe"), std::string::npos) << err;
  // --experts-dir: a subfolder without adapter_config.json is an error naming it, never skipped.
  const std::string dir = copy_experts();
  fs::create_directories(dir + "/logs");
  EXPECT_EQ(run_cli("static --base " + base() + " --experts-dir " + dir + " --out " + dup, nullptr, &err), 2);
  EXPECT_NE(err.find(dir + "/logs"), std::string::npos) << err;
  EXPECT_NE(err.find("adapter_config.json"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dup));
}

// A Hugging Face cache laid out as huggingface_hub's file_download.py leaves it: refs/main holds
// the commit, snapshots/<commit>/ links every file to ../../blobs/<sha256> (one more ../ per
// subfolder level).
class HubCache : public Gr00tRuns {
 protected:
  static constexpr const char* kCommit = "0123456789abcdef0123456789abcdef01234567";
  std::string make_cache(const std::string& source, const std::string& org, const std::string& name) {
    const fs::path repo = fs::path(scratch_ / "hub") / ("models--" + org + "--" + name);
    fs::create_directories(repo / "refs");
    fs::create_directories(repo / "blobs");
    write_file((repo / "refs/main").string(), std::string(kCommit));  // no trailing newline, as the hub writes it
    for (const auto& rel : names_below(source)) {
      const std::string digest = sha256_file(source + "/" + rel);
      fs::copy_file(source + "/" + rel, repo / "blobs" / digest, fs::copy_options::skip_existing);
      const fs::path link = repo / "snapshots" / kCommit / rel;
      fs::create_directories(link.parent_path());
      std::string up = "../../";
      for (const char c : rel) up += c == '/' ? "../" : "";
      fs::create_symlink(up + "blobs/" + digest, link);
    }
    return scratch_ / "hub";
  }
};

TEST_F(HubCache, ABaseNamedByHubIdIsResolvedOfflineAndMirroredByName) {
  const std::string cache = make_cache(base(), "nvidia", "GR00T-N1.5-3B");
  ::setenv("HF_HUB_CACHE", cache.c_str(), 1);
  const std::string out = scratch_ / "out";
  std::string err;
  const int rc = run_cli("static --base nvidia/GR00T-N1.5-3B --experts-dir " + experts() + " --out " + out, nullptr, &err);
  const int verify_rc = run_cli("verify --base nvidia/GR00T-N1.5-3B@" + std::string(kCommit) + " " + out);
  std::string missing_err;
  const int missing_rc = run_cli("static --base nvidia/GR00T-N1.5-3B@v2 --experts-dir " + experts() + " --out " + out + "-2", nullptr, &missing_err);
  ::unsetenv("HF_HUB_CACHE");
  ASSERT_EQ(rc, 0) << err;
  EXPECT_EQ(verify_rc, 0);
  // Every file under the snapshot's own names, none outside the output, shards byte-equal to
  // a merge of the plain folder.
  std::vector<std::string> expected = names_below(base());
  expected.push_back("pwmerge.json");
  expected.push_back("README.md");
  std::sort(expected.begin(), expected.end());
  EXPECT_EQ(names_below(out), expected);
  EXPECT_NE(read_text(out + "/README.md").find("base_model: \"nvidia/GR00T-N1.5-3B\"\n"), std::string::npos)
      << "a base named by Hub id is named so on the card";
  const std::string plain = scratch_ / "plain";
  ASSERT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + plain), 0);
  const Checkpoint merged = Checkpoint::open(plain);
  for (const auto& shard : merged.shard_names()) EXPECT_EQ(read_file(out + "/" + shard), read_file(plain + "/" + shard));
  EXPECT_EQ(missing_rc, 1);
  EXPECT_NE(missing_err.find("huggingface-cli download nvidia/GR00T-N1.5-3B --revision v2"), std::string::npos) << missing_err;
  EXPECT_NE(missing_err.find("never downloads"), std::string::npos) << missing_err;
  EXPECT_FALSE(fs::exists(out + "-2"));
}

TEST_F(HubCache, ExpertsNamedByHubIdAreNamedAfterTheRepository) {
  const std::string cache = make_cache(run(0), "lab", "pick-bowl");
  ::setenv("HF_HUB_CACHE", cache.c_str(), 1);
  std::string out, err;
  const int rc = run_cli("static --format adapter --expert lab/pick-bowl --expert " + run(1) + " --out " + (scratch_ / "a") + " --json", &out, &err);
  ::unsetenv("HF_HUB_CACHE");
  ASSERT_EQ(rc, 0) << err;
  EXPECT_EQ(parse_json_strict(out, "static")["parameters"]["experts"], (Json{"pick-bowl", "expert-01"}));
}

}  // namespace
}  // namespace pwmerge::test

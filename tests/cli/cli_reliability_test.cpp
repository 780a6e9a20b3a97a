// Nothing lost, whatever the input or the fault: outputs never replace or land inside an input,
// non-finite merges are never written, --threads is capped, and an interrupt or a worker error
// in the middle of a many-module run stops it cleanly (no output, no staging, inputs intact).
// The interrupt and worker-error cases run many modules through the pool, so the sanitizer
// build checks that no queued task outlives the state it reads.
#include "util/test_util.h"

#include <pwmerge/formats/json.h>
#include <pwmerge/formats/safetensors.h>
#include <pwmerge/formats/sha256.h>

#include <gtest/gtest.h>

#include <chrono>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <thread>
#include <unistd.h>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

// path -> sha256 of every file below `folder` (links followed), to prove inputs untouched.
std::map<std::string, std::string> tree_digest(const std::string& folder) {
  std::map<std::string, std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(folder))
    if (e.is_regular_file()) out[e.path().lexically_relative(folder).generic_string()] = sha256_file(e.path().string());
  return out;
}

bool staging_left(const std::string& folder) {
  for (const auto& e : fs::recursive_directory_iterator(folder))
    if (e.path().filename().string().find(".pwmerge") != std::string::npos) return true;
  return false;
}

class Reliability : public ::testing::Test {
 protected:
  void SetUp() override { ASSERT_EQ(run_cli("synth --experts 3 --seed 1 --calib 8 --contexts 2 --out " + bank()), 0); }
  std::string bank() const { return dir_ / "bank"; }
  std::string base() const { return bank() + "/base"; }
  std::string experts() const { return bank() + "/experts"; }
  void expect_usage_refusal(const std::string& args, const std::vector<std::string>& needles) {
    const auto before = tree_digest(bank());
    std::string err;
    EXPECT_EQ(run_cli(args, nullptr, &err), 2) << args << "\n" << err;
    for (const auto& n : needles) EXPECT_NE(err.find(n), std::string::npos) << "missing '" << n << "' in: " << err;
    EXPECT_EQ(tree_digest(bank()), before) << args;
    EXPECT_FALSE(staging_left(dir_.path())) << args;
  }
  TempDir dir_;
};

TEST_F(Reliability, AnOutputIsNeverAnInputNorInsideOneNorHoldsOne) {
  const std::string merge = "static --base " + base() + " --experts-dir " + experts() + " --force --out ";
  expect_usage_refusal(merge + base(), {base(), "is an input"});
  expect_usage_refusal(merge + base() + "/config.json", {"lies inside the input", base()});
  expect_usage_refusal(merge + base() + "/merged", {"lies inside the input", base()});
  expect_usage_refusal(merge + experts(), {"is an input", experts()});  // --experts-dir itself is an input
  expect_usage_refusal(merge + experts() + "/merged", {"lies inside the input", experts()});
  expect_usage_refusal(merge + bank(), {"contains the input"});
  expect_usage_refusal(merge + experts() + "/expert-01/checkpoint-2000", {"lies inside the input", experts() + "/expert-01"});
  expect_usage_refusal("static --format adapter --expert " + experts() + "/expert-00 --force --out " + experts(),
                       {"contains the input", experts() + "/expert-00"});
  // Through a symlink to the base: resolved before comparing.
  fs::create_directory_symlink(base(), dir_ / "base-link");
  expect_usage_refusal(merge + (dir_ / "base-link"), {"is an input"});
  // calib reduce onto its own raw file.
  const std::string raw = bank() + "/calib.safetensors";
  expect_usage_refusal("calib reduce --experts-dir " + experts() + " --raw " + raw + " --out " + raw + " --force", {"is an input", raw});
  // route's compiled policy onto its context file or into the base.
  ASSERT_EQ(run_cli("synth --experts 3 --seed 1 --contexts 2 --out " + (dir_ / "rbank")), 0);
  const std::string ctx = dir_ / "rbank/contexts.safetensors";
  std::string err;
  EXPECT_EQ(run_cli("route --experts-dir " + (dir_ / "rbank/experts") + " --context " + ctx + " --episode 0 --base " + (dir_ / "rbank/base") +
                        " --out " + ctx + " --force",
                    nullptr, &err),
            2)
      << err;
  EXPECT_TRUE(fs::is_regular_file(ctx));
}

TEST_F(Reliability, NonFiniteMergesAreRefusedNamingTheModule) {
  const std::string cfg = experts() + "/expert-01/adapter_config.json";
  Json config = read_json_file(cfg);
  config["lora_alpha"] = 1e300;
  write_file(cfg, config.dump(2));
  const std::string out = dir_ / "out";
  std::string err;
  EXPECT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + out, nullptr, &err), 1) << err;
  EXPECT_NE(err.find("not finite"), std::string::npos) << err;
  EXPECT_NE(err.find("action_head."), std::string::npos) << err;
  EXPECT_NE(err.find("'expert-01'"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(out));
  EXPECT_EQ(run_cli("static --format adapter --experts-dir " + experts() + " --out " + out, nullptr, &err), 1) << err;
  EXPECT_FALSE(fs::exists(out));
  config["lora_alpha"] = 16;
  write_file(cfg, config.dump(2));
  EXPECT_EQ(run_cli("static --method ta --weights 1e308,1e308,1 --base " + base() + " --experts-dir " + experts() + " --out " + out, nullptr, &err), 1)
      << err;
  EXPECT_NE(err.find("not finite"), std::string::npos) << err;
  // A merge that F16 cannot hold is refused too, rather than written as infinities.
  EXPECT_EQ(run_cli("static --method ta --weights 1e8,1e8,1 --dtype f16 --base " + base() + " --experts-dir " + experts() + " --out " + out, nullptr, &err), 1)
      << err;
  EXPECT_NE(err.find("F16"), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(out));
  EXPECT_FALSE(staging_left(dir_.path()));
}

TEST_F(Reliability, HostilePatternsRunInLinearTimeOrAreRefused) {
  // `([a-z_0-9.]+)+Q` backtracked for more than 10 minutes per module name under std::regex
  // (the test's timeout would catch a return of that); RE2 decides it in linear time.
  const std::string cfg = experts() + "/expert-00/adapter_config.json";
  Json config = read_json_file(cfg);
  config["rank_pattern"] = {{"([a-z_0-9.]+)+Q", 4}};
  config["alpha_pattern"] = {{"(" + std::string(3000, '(') + "x" + std::string(3000, ')') + ")", 4}};  // deep nesting: no stack overflow
  write_file(cfg, config.dump(2));
  std::string out, err;
  EXPECT_EQ(run_cli("inspect --json " + experts() + "/expert-00", &out, &err), 0) << err;
  EXPECT_EQ(parse_json_strict(out, "inspect")["r"], 8);
  EXPECT_EQ(run_cli("route --experts-dir " + experts() + " --layers '([a-z_0-9.]+)+Q' --context " + bank() + "/contexts.safetensors", nullptr, &err), 2);
  EXPECT_NE(err.find("matches no"), std::string::npos) << err;
  // Backreferences and lookaround cannot be matched in linear time: refused, naming file and key.
  config["rank_pattern"] = {{"(to_q)\\1", 4}};
  write_file(cfg, config.dump(2));
  EXPECT_EQ(run_cli("inspect " + experts() + "/expert-00", nullptr, &err), 1);
  EXPECT_NE(err.find("expert-00/adapter_config.json"), std::string::npos) << err;
  EXPECT_NE(err.find("rank_pattern."), std::string::npos) << err;
  EXPECT_NE(err.find("backreferences"), std::string::npos) << err;
  EXPECT_EQ(err.find('\n'), err.size() - 1) << "one line: " << err;
}

// verify derives the interface from the base, so a manifest edited to say "none" (with the
// hashes of the tampered file updated) cannot hide a changed frozen tensor.
TEST_F(Reliability, VerifyCannotBeForgedAndRefusesIrregularEntries) {
  const std::string out = dir_ / "merged";
  ASSERT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + out), 0);
  const std::string shard = out + "/model-00003-of-00003.safetensors";
  {
    const SafetensorsFile file = SafetensorsFile::open(shard);
    const TensorInfo* t = nullptr;
    for (const auto& x : file.tensors())
      if (x.name.rfind("action_head.action_decoder.", 0) == 0) t = &x;
    ASSERT_NE(t, nullptr);
    const auto at = static_cast<std::streamoff>(file.data_start() + t->begin);
    fs::permissions(shard, fs::perms::owner_write, fs::perm_options::add);
    std::fstream f(shard, std::ios::in | std::ios::out | std::ios::binary);
    f.seekg(at);
    char byte = 0;
    f.read(&byte, 1);
    byte ^= 1;
    f.seekp(at);
    f.write(&byte, 1);
  }
  Json manifest = read_json_file(out + "/pwmerge.json");
  for (auto& f : manifest["outputs"])
    if (f["path"] == "model-00003-of-00003.safetensors") f["sha256"] = sha256_file(shard);
  manifest["interface"] = {{"profile", {{"name", "none"}, {"frozen_tensors", Json::array()}, {"frozen_files", Json::array()}}},
                           {"checks", "enforced"}, {"verified", true}};
  write_file(out + "/pwmerge.json", manifest.dump(2));
  std::string text, err;
  EXPECT_EQ(run_cli("verify --base " + base() + " " + out, &text, &err), 3);
  EXPECT_NE(err.find("records the interface profile 'none' but the base calls for 'gr00t-n1.5'"), std::string::npos) << err;
  EXPECT_NE(err.find("frozen tensor action_head.action_decoder."), std::string::npos) << err;
  // A manifest that does not parse: a verify finding (exit 3), not an error.
  write_file(out + "/pwmerge.json", std::string("{\"outputs\": ["));
  EXPECT_EQ(run_cli("verify --base " + base() + " " + out, nullptr, &err), 3) << err;
  EXPECT_NE(err.find("does not parse"), std::string::npos) << err;
  // Special files, dangling links and empty folders beside the listed files.
  const std::string clean = dir_ / "clean";
  ASSERT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + clean), 0);
  ASSERT_EQ(run_cli("verify --base " + base() + " " + clean), 0);
  fs::create_directory(clean + "/empty");
  fs::create_symlink("nowhere", clean + "/dangling");
  ASSERT_EQ(::mkfifo((clean + "/fifo").c_str(), 0600), 0);
  EXPECT_EQ(run_cli("verify --base " + base() + " " + clean, nullptr, &err), 3);
  EXPECT_NE(err.find("empty is empty"), std::string::npos) << err;
  EXPECT_NE(err.find("dangling is a dangling"), std::string::npos) << err;
  EXPECT_NE(err.find("fifo is not a regular file"), std::string::npos) << err;
}

TEST_F(Reliability, ADanglingExpertLinkIsRefusedAndStaleStagesAreCleaned) {
  fs::create_directory_symlink(dir_ / "no-such-expert", experts() + "/expert-09");
  std::string err;
  EXPECT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + (dir_ / "out"), nullptr, &err), 2);
  EXPECT_NE(err.find("expert-09"), std::string::npos) << err;
  EXPECT_NE(err.find("dangling or looping"), std::string::npos) << err;
  fs::remove(experts() + "/expert-09");
  fs::create_directory_symlink(experts() + "/loop", experts() + "/loop");
  EXPECT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + (dir_ / "out"), nullptr, &err), 2);
  EXPECT_NE(err.find("loop"), std::string::npos) << err;
  fs::remove(experts() + "/loop");
  // The stage of a run killed outright is removed by the next run to that destination; the
  // stage of a run still alive (its folder locked) is left alone.
  const std::string stale = dir_ / ".out.pwmerge-tmp-dead01", live = dir_ / ".out.pwmerge-tmp-live01";
  fs::create_directories(stale + "/partial");
  fs::create_directories(live);
  const int fd = ::open(live.c_str(), O_RDONLY | O_DIRECTORY);
  ASSERT_GE(fd, 0);
  ASSERT_EQ(::flock(fd, LOCK_EX), 0);
  EXPECT_EQ(run_cli("static --base " + base() + " --experts-dir " + experts() + " --out " + (dir_ / "out"), nullptr, &err), 0) << err;
  EXPECT_FALSE(fs::exists(stale));
  EXPECT_TRUE(fs::exists(live));
  ::close(fd);
  EXPECT_TRUE(fs::exists(dir_ / "out/pwmerge.json"));
}

TEST_F(Reliability, ThreadsAreCapped) {
  std::string err;
  EXPECT_EQ(run_cli("static --threads 100000 --base " + base() + " --experts-dir " + experts() + " --out " + (dir_ / "out"), nullptr, &err), 2);
  EXPECT_NE(err.find("--threads"), std::string::npos) << err;
}

TEST_F(Reliability, AWorkerErrorInTheMiddleOfManyModulesLeavesNothing) {
  // A NaN in a late module's factor: the worker that loads it throws while others are queued.
  const std::string weights = experts() + "/expert-02/adapter_model.safetensors";
  std::size_t begin = 0;
  {
    const SafetensorsFile file = SafetensorsFile::open(weights);
    const TensorInfo* t = nullptr;
    for (const auto& x : file.tensors())
      if (x.name == "base_model.model.action_head.model.transformer_blocks.9.attn1.to_v.lora_A.weight") t = &x;
    ASSERT_NE(t, nullptr);
    begin = static_cast<std::size_t>(file.data_start() + t->begin);
  }
  {
    std::fstream f(weights, std::ios::in | std::ios::out | std::ios::binary);
    const float nan = std::numeric_limits<float>::quiet_NaN();
    f.seekp(static_cast<std::streamoff>(begin));
    f.write(reinterpret_cast<const char*>(&nan), sizeof nan);
  }
  const auto before = tree_digest(bank());
  const std::string out = dir_ / "out";
  std::string err;
  for (const std::string format : {"checkpoint", "adapter"}) {
    EXPECT_EQ(run_cli("static --threads 4 --format " + format + " --base " + base() + " --experts-dir " + experts() + " --lambda 0.1:1.0:0.1 --out " + out,
                      nullptr, &err),
              1)
        << err;
    EXPECT_NE(err.find("transformer_blocks.9.attn1.to_v.lora_A"), std::string::npos) << err;
    EXPECT_FALSE(fs::exists(out));
    EXPECT_FALSE(staging_left(dir_.path()));
  }
  EXPECT_EQ(tree_digest(bank()), before);
}

TEST_F(Reliability, SigtermStopsALongRunWithinSecondsAndLeavesNothing) {
  // A 200-value lambda sweep writes 200 checkpoints: long enough to be interrupted mid-way.
  const std::string out = dir_ / "sweep";
  const std::string cmd = std::string(PWMERGE_CLI_PATH) + " static --threads 4 --base " + base() + " --experts-dir " + experts() +
                          " --lambda 0.005:1.0:0.005 --out " + out;
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    ::execl("/bin/sh", "sh", "-c", ("exec " + cmd + " 2>/dev/null").c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  // Wait until the run has started writing (its staging folder exists), then interrupt it.
  const auto start = std::chrono::steady_clock::now();
  while (!staging_left(dir_.path()) && std::chrono::steady_clock::now() - start < std::chrono::seconds(20))
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  ASSERT_EQ(::kill(child, SIGTERM), 0);
  const auto signalled = std::chrono::steady_clock::now();
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - signalled).count();
  ASSERT_TRUE(WIFEXITED(status));
  if (WEXITSTATUS(status) == 0) GTEST_SKIP() << "the sweep finished before the signal (" << seconds << " s)";
  EXPECT_EQ(WEXITSTATUS(status), 1);
  EXPECT_LT(seconds, 5.0);  // a bound on responsiveness, generous for a loaded CI machine
  EXPECT_FALSE(fs::exists(out));
  EXPECT_FALSE(staging_left(dir_.path()));
}

// A base shard truncated, or replaced by rename, while a long sweep runs: a clear error naming
// the change (never SIGBUS from a mapping, never a manifest hashing other bytes than were read),
// nothing at the destination.
TEST_F(Reliability, AnInputChangedDuringTheRunIsAnErrorNotAWrongManifest) {
  for (const std::string change : {"truncate", "replace"}) {
    SCOPED_TRACE(change);
    const std::string base_copy = dir_ / ("base-" + change);
    fs::copy(base(), base_copy, fs::copy_options::recursive);
    const std::string shard = base_copy + "/model-00003-of-00003.safetensors";
    const std::string out = dir_ / ("sweep-" + change);
    const std::string err_file = dir_ / ("err-" + change);
    const std::string cmd = std::string(PWMERGE_CLI_PATH) + " static --threads 2 --base " + base_copy + " --experts-dir " + experts() +
                            " --lambda 0.01:1.0:0.01 --out " + out + " 2>" + err_file;
    const pid_t child = ::fork();
    ASSERT_GE(child, 0);
    if (child == 0) {
      ::execl("/bin/sh", "sh", "-c", ("exec " + cmd).c_str(), static_cast<char*>(nullptr));
      ::_exit(127);
    }
    const auto start = std::chrono::steady_clock::now();
    while (!staging_left(dir_.path()) && std::chrono::steady_clock::now() - start < std::chrono::seconds(20))
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    if (change == "truncate") {
      fs::resize_file(shard, fs::file_size(shard) / 2);
    } else {
      fs::copy_file(shard, shard + ".new");
      fs::rename(shard + ".new", shard);  // same bytes, another file: the run must still notice
    }
    int status = 0;
    ASSERT_EQ(::waitpid(child, &status, 0), child);
    ASSERT_TRUE(WIFEXITED(status)) << "killed by a signal";
    if (WEXITSTATUS(status) == 0) {
      GTEST_SKIP() << "the sweep finished before the change";
    }
    const auto bytes = read_file(err_file);
    const std::string err(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    EXPECT_EQ(WEXITSTATUS(status), 1) << err;
    EXPECT_NE(err.find("changed during"), std::string::npos) << err;
    EXPECT_FALSE(fs::exists(out));
    EXPECT_FALSE(staging_left(dir_.path()));
  }
}

}  // namespace
}  // namespace pwmerge::test

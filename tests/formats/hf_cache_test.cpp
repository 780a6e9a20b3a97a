// Hub ids resolved offline from a Hugging Face cache (huggingface_hub file_download.py layout:
// models--<org>--<name>/refs/<rev> holding the commit, snapshots/<commit>/), and the default
// names of expert folders.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/hf_cache.h>
#include <pwmerge/formats/peft.h>

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

TEST(HubId, ParsesRepoAndRevision) {
  const auto plain = parse_hub_id("nvidia/GR00T-N1.5-3B");
  ASSERT_TRUE(plain);
  EXPECT_EQ(plain->repo, "nvidia/GR00T-N1.5-3B");
  EXPECT_EQ(plain->revision, "main");
  const auto pinned = parse_hub_id("org/name@refs/pr/1");
  ASSERT_TRUE(pinned);
  EXPECT_EQ(pinned->revision, "refs/pr/1");
  for (const char* bad : {"name", "a/b/c", "/abs/path", "org/", "/name", "org/na me", "org/name@", "org/name@../x", "org/..", "../x"})
    EXPECT_FALSE(parse_hub_id(bad)) << bad;
}

class HubCacheDir : public ::testing::Test {
 protected:
  static constexpr const char* kCommit = "aaaaaaaaaabbbbbbbbbbccccccccccdddddddddd";
  void SetUp() override {
    repo_ = fs::path(dir_ / "hub") / "models--org--name";
    fs::create_directories(repo_ / "refs");
    fs::create_directories(repo_ / "snapshots" / kCommit);
    write_file((repo_ / "refs/main").string(), std::string(kCommit));
  }
  TempDir dir_;
  fs::path repo_;
};

TEST_F(HubCacheDir, ResolvesRefsAndCommitsToTheSnapshot) {
  const std::string snapshot = (repo_ / "snapshots" / kCommit).string();
  EXPECT_EQ(resolve_hub_snapshot({"org/name", "main"}, dir_ / "hub"), snapshot);
  EXPECT_EQ(resolve_hub_snapshot({"org/name", kCommit}, dir_ / "hub"), snapshot);  // a commit names the snapshot directly
  const Caught missing_rev = catch_error([&] { resolve_hub_snapshot({"org/name", "v1"}, dir_ / "hub"); });
  ASSERT_TRUE(missing_rev.thrown);
  EXPECT_NE(missing_rev.what.find("huggingface-cli download org/name --revision v1"), std::string::npos) << missing_rev.what;
  const Caught missing_repo = catch_error([&] { resolve_hub_snapshot({"org/other", "main"}, dir_ / "hub"); });
  ASSERT_TRUE(missing_repo.thrown);
  EXPECT_NE(missing_repo.what.find("org/other is not in the Hugging Face cache"), std::string::npos) << missing_repo.what;
  write_file((repo_ / "refs/main").string(), std::string("not-a-hash"));
  const Caught bad_ref = catch_error([&] { resolve_hub_snapshot({"org/name", "main"}, dir_ / "hub"); });
  ASSERT_TRUE(bad_ref.thrown);
  EXPECT_EQ(bad_ref.category, ErrorCategory::kFormat);
}

TEST_F(HubCacheDir, CacheFolderFollowsTheHubsEnvironmentVariables) {
  const char* saved[] = {std::getenv("HF_HUB_CACHE"), std::getenv("HF_HOME"), std::getenv("XDG_CACHE_HOME")};
  ASSERT_TRUE(!saved[0] && !saved[1]) << "the test environment sets HF_HUB_CACHE or HF_HOME";
  ::setenv("XDG_CACHE_HOME", "/x", 1);
  EXPECT_EQ(hub_cache_dir(), "/x/huggingface/hub");
  ::setenv("HF_HOME", "/h", 1);
  EXPECT_EQ(hub_cache_dir(), "/h/hub");
  ::setenv("HF_HUB_CACHE", "/c", 1);
  EXPECT_EQ(hub_cache_dir(), "/c");
  // A local path always wins over a Hub id of the same spelling.
  ::setenv("HF_HUB_CACHE", (dir_ / "hub").c_str(), 1);
  fs::create_directories(dir_ / "org/name");
  const fs::path cwd = fs::current_path();
  fs::current_path(dir_.path());
  EXPECT_EQ(resolve_model_path("org/name"), "org/name");
  fs::current_path(cwd);
  EXPECT_EQ(resolve_model_path("org/name"), (repo_ / "snapshots" / kCommit).string());
  ::unsetenv("HF_HUB_CACHE");
  ::unsetenv("HF_HOME");
  if (saved[2]) ::setenv("XDG_CACHE_HOME", saved[2], 1);
  else ::unsetenv("XDG_CACHE_HOME");
}

TEST(Folder, NamesAreTheFoldersOwnNotLinkTargets) {
  TempDir dir;
  fs::create_directories(dir / "blobs");
  fs::create_directories(dir / "snap/sub");
  write_file(dir / "blobs/1", std::string("a"));
  write_file(dir / "blobs/2", std::string("b"));
  fs::create_symlink("../blobs/1", dir / "snap/config.json");
  fs::create_symlink("../../blobs/2", dir / "snap/sub/notes.txt");
  const std::vector<std::string> expected = {"config.json", "sub/notes.txt"};
  EXPECT_EQ(regular_files_below(dir / "snap"), expected);
  EXPECT_EQ(regular_files_below(dir / "snap/"), expected);
}

TEST(ExpertNames, CheckpointFoldersAreNamedAfterTheirRun) {
  EXPECT_EQ(default_expert_name("/runs/pick-bowl"), "pick-bowl");
  EXPECT_EQ(default_expert_name("/runs/pick-bowl/"), "pick-bowl");
  EXPECT_EQ(default_expert_name("/runs/pick-bowl/checkpoint-500"), "pick-bowl-checkpoint-500");
  EXPECT_EQ(default_expert_name("/runs/pick-bowl/checkpoint-500/"), "pick-bowl-checkpoint-500");
  EXPECT_EQ(default_expert_name("/runs/checkpoint-best"), "checkpoint-best");  // not a step
  EXPECT_TRUE(is_safe_expert_name("expert-00.v2_b"));
  for (const char* bad : {"", "-x", ".x", "a b", "a/b", "a=b", "ä"}) EXPECT_FALSE(is_safe_expert_name(bad)) << bad;
}

}  // namespace
}  // namespace pwmerge::test

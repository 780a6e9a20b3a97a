// The input digest cache (formats/hash_cache.h): a hit only for the same file in the same
// state, a miss after any rewrite, never an entry for a file whose timestamps may not have
// ticked yet, and bad entries treated as misses.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/hash_cache.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/sha256.h>

#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include <fcntl.h>
#include <sys/stat.h>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

// The one entry a cache folder holds.
std::string only_entry(const std::string& dir) {
  std::vector<std::string> entries;
  for (const auto& e : fs::directory_iterator(dir)) entries.push_back(e.path().string());
  EXPECT_EQ(entries.size(), 1u);
  return entries.empty() ? std::string() : entries.front();
}

TEST(HashCache, HitsOnlyTheFileInTheStateItWasReadIn) {
  TempDir dir;
  const std::string file = dir / "weights.bin", cache_dir = dir / "cache";
  write_file(file, std::string(3 << 20, 'a'));
  const HashCache cache(cache_dir);
  const std::string want = sha256_file(file);

  // Just written: read, and no entry (its mtime may not have ticked since).
  HashCache::Digest d = cache.digest(file);
  EXPECT_EQ(d.sha256, want);
  EXPECT_FALSE(d.from_cache);
  EXPECT_TRUE(fs::is_empty(cache_dir));

  std::this_thread::sleep_for(std::chrono::milliseconds(2100));
  d = cache.digest(file);  // read again, now recorded
  EXPECT_FALSE(d.from_cache);
  EXPECT_EQ(d.sha256, want);
  const std::string entry = only_entry(cache_dir);
  d = cache.digest(file);
  EXPECT_TRUE(d.from_cache);
  EXPECT_EQ(d.sha256, want);

  // The entry is what is returned on a hit (the file is not read): the trust the header names.
  Json forged = read_ordered_json_file(entry);
  forged["sha256"] = std::string(64, '0');
  std::ofstream(entry, std::ios::trunc) << forged.dump();
  EXPECT_EQ(cache.digest(file).sha256, std::string(64, '0'));

  // Same size, same mtime restored, other bytes: ctime moved, so a miss with the new digest.
  struct stat before {};
  ASSERT_EQ(::stat(file.c_str(), &before), 0);
  {
    std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(100);
    f.put('b');
  }
  const timespec times[2] = {before.st_atim, before.st_mtim};
  ASSERT_EQ(::utimensat(AT_FDCWD, file.c_str(), times, 0), 0);
  struct stat after {};
  ASSERT_EQ(::stat(file.c_str(), &after), 0);
  ASSERT_EQ(after.st_size, before.st_size);
  ASSERT_EQ(after.st_mtim.tv_nsec, before.st_mtim.tv_nsec);
  d = cache.digest(file);
  EXPECT_FALSE(d.from_cache);
  EXPECT_EQ(d.sha256, sha256_file(file));
  EXPECT_NE(d.sha256, want);
}

TEST(HashCache, MalformedEntriesAreMissesAndABadFolderIsAnError) {
  TempDir dir;
  const std::string file = dir / "config.json", cache_dir = dir / "cache";
  write_file(file, std::string("{}\n"));
  std::this_thread::sleep_for(std::chrono::milliseconds(2100));
  const HashCache cache(cache_dir);
  ASSERT_FALSE(cache.digest(file).from_cache);
  const std::string entry = only_entry(cache_dir);
  for (const std::string& bad : {std::string("not json"), std::string("{\"sha256\": 7}"), std::string()}) {
    std::ofstream(entry, std::ios::trunc) << bad;
    const HashCache::Digest d = cache.digest(file);
    EXPECT_FALSE(d.from_cache) << bad;
    EXPECT_EQ(d.sha256, sha256_file(file)) << bad;
    EXPECT_TRUE(cache.digest(file).from_cache) << "rewritten after " << bad;
  }
  // A digest that is not 64 lower-case hex digits is not taken either.
  Json j = read_ordered_json_file(entry);
  j["sha256"] = "ABC";
  std::ofstream(entry, std::ios::trunc) << j.dump();
  EXPECT_FALSE(cache.digest(file).from_cache);

  const Caught not_a_folder = catch_error([&] { HashCache{file}; });
  EXPECT_TRUE(not_a_folder.thrown);
  EXPECT_EQ(not_a_folder.category, ErrorCategory::kIo);
  EXPECT_EQ(not_a_folder.path, file);
  const Caught missing = catch_error([&] { (void)cache.digest(dir / "absent"); });
  EXPECT_TRUE(missing.thrown);
  EXPECT_EQ(missing.category, ErrorCategory::kIo);
}

}  // namespace
}  // namespace pwmerge::test

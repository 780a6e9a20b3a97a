// Atomic outputs: OutputFile, copy_file_verbatim, StagedDirectory.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/formats/sha256.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <vector>

#include <csignal>
#include <fcntl.h>
#include <sys/resource.h>
#include <unistd.h>

namespace pwmerge::test {
namespace fs = std::filesystem;
namespace {

std::vector<std::byte> noise(std::size_t n, std::uint64_t seed) {
  std::vector<std::byte> out(n);
  std::uint64_t s = seed * 0x9E3779B97F4A7C15ull + 1;
  for (auto& b : out) {
    s ^= s << 13;
    s ^= s >> 7;
    s ^= s << 17;
    b = static_cast<std::byte>(s >> 56);
  }
  return out;
}

std::string read_text(const std::string& path) {
  const auto bytes = read_file(path);
  return std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size());
}

std::vector<std::string> entries_of(const std::string& folder) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(folder)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

template <typename F>
void expect_error(F&& f, ErrorCategory category, const std::string& expect) {
  try {
    f();
    ADD_FAILURE() << "no error";
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), category) << e.what();
    EXPECT_NE(std::string(e.what()).find(expect), std::string::npos) << "expected \"" << expect << "\" in: " << e.what();
  }
}

// ---------------------------------------------------------------------------------------------
// OutputFile.

TEST(OutputFile, FinishedFileHasExactlyTheBytesWritten) {
  TempDir dir;
  const auto big = noise((1u << 20) + 12345, 1);  // larger than the 1 MiB buffer
  const auto small = noise(100, 2);
  {
    OutputFile f(dir / "out.bin");
    f.write(std::string_view("head"));
    f.write(small);
    f.write(big);
    f.write(small);
    f.write(std::string_view(""));
    EXPECT_EQ(f.bytes_written(), 4 + 100 + big.size() + 100);
    EXPECT_EQ(f.path(), dir / "out.bin");
    f.finish();
  }
  std::vector<std::byte> expected{std::byte{'h'}, std::byte{'e'}, std::byte{'a'}, std::byte{'d'}};
  expected.insert(expected.end(), small.begin(), small.end());
  expected.insert(expected.end(), big.begin(), big.end());
  expected.insert(expected.end(), small.begin(), small.end());
  EXPECT_EQ(read_file(dir / "out.bin"), expected);
}

TEST(OutputFile, NotFinishedLeavesNoFile) {
  TempDir dir;
  {
    OutputFile f(dir / "partial.bin");
    f.write(noise(5000, 3));
    EXPECT_TRUE(fs::exists(dir / "partial.bin"));  // it exists while being written...
  }
  EXPECT_FALSE(fs::exists(dir / "partial.bin"));  // ...and is gone without finish()
  EXPECT_TRUE(entries_of(dir.path()).empty());
}

TEST(OutputFile, NotFinishedBecauseOfAnExceptionLeavesNoFile) {
  TempDir dir;
  try {
    OutputFile f(dir / "partial.bin");
    f.write(std::string_view("abc"));
    throw std::runtime_error("interrupted");
  } catch (const std::runtime_error&) {
  }
  EXPECT_FALSE(fs::exists(dir / "partial.bin"));
}

TEST(OutputFile, RefusesAnExistingFile) {
  TempDir dir;
  write_file(dir / "taken", std::string("keep me"));
  expect_error([&] { OutputFile f(dir / "taken"); }, ErrorCategory::kIo, dir / "taken");
  EXPECT_EQ(read_text(dir / "taken"), "keep me");  // not truncated, not removed
  expect_error([&] { OutputFile f(dir / "no-such-folder/x"); }, ErrorCategory::kIo, "no-such-folder");
}

TEST(OutputFile, AppendFromFileCopiesARange) {
  TempDir dir;
  const auto source = noise(3 * (1u << 20) + 7, 4);
  write_file(dir / "src.bin", source);
  {
    OutputFile f(dir / "dst.bin");
    f.write(std::string_view("X"));
    f.append_from_file(dir / "src.bin", 1000, 2 * (1u << 20));
    f.write(std::string_view("Y"));
    f.append_from_file(dir / "src.bin", source.size() - 3, 3);
    f.append_from_file(dir / "src.bin", 5, 0);
    EXPECT_EQ(f.bytes_written(), 1 + 2 * (1u << 20) + 1 + 3);
    f.finish();
  }
  std::vector<std::byte> expected{std::byte{'X'}};
  expected.insert(expected.end(), source.begin() + 1000, source.begin() + 1000 + 2 * (1u << 20));
  expected.push_back(std::byte{'Y'});
  expected.insert(expected.end(), source.end() - 3, source.end());
  EXPECT_EQ(read_file(dir / "dst.bin"), expected);
}

// Whether this process's open descriptor of `path` has O_DIRECT set, read from the kernel's
// own account of it (/proc/self/fdinfo); nullopt when no descriptor of `path` is open.
std::optional<bool> open_with_direct_io(const std::string& path) {
  for (const auto& entry : fs::directory_iterator("/proc/self/fd")) {
    std::error_code ec;
    if (fs::read_symlink(entry.path(), ec) != fs::path(path) || ec) continue;
    std::ifstream info("/proc/self/fdinfo/" + entry.path().filename().string());
    for (std::string key; info >> key;)
      if (key == "flags:") {
        std::string octal;
        info >> octal;
        return (std::stoul(octal, nullptr, 8) & O_DIRECT) != 0;
      }
  }
  return std::nullopt;
}

// Whether the filesystem holding `folder` opens files for direct I/O at all.
bool takes_direct_io(const std::string& folder) {
  const std::string probe = folder + "/direct-io-probe";
  const int fd = ::open(probe.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_DIRECT, 0644);
  if (fd < 0) return false;
  ::close(fd);
  ::unlink(probe.c_str());
  return true;
}

std::vector<std::byte> concatenated(const std::vector<std::vector<std::byte>>& parts) {
  std::vector<std::byte> out;
  for (const auto& p : parts) out.insert(out.end(), p.begin(), p.end());
  return out;
}

TEST(OutputFile, WritesFullBuffersDirectlyAndKeepsEveryByteAndTheDigest) {
  TempDir dir;
  const std::string folder = fs::canonical(dir.path()).string();
  if (!takes_direct_io(folder)) GTEST_SKIP() << folder << " refuses O_DIRECT; the page-cache route is tested below";
  // 3 MiB, 3 bytes, 5 MiB + 3 (hashed beside the copy), three 4 KiB blocks, 1 byte: buffers of
  // 4 MiB fill across writes, and the file ends in a partial block.
  const std::vector<std::vector<std::byte>> parts = {noise(3u << 20, 5), noise(3, 6), noise((5u << 20) + 3, 7), noise(3 * 4096, 8), noise(1, 9)};
  const std::string path = folder + "/direct.bin";
  std::string digest;
  {
    OutputFile f(path);
    for (std::size_t i = 0; i < 3; ++i) f.write(parts[i]);
    EXPECT_EQ(open_with_direct_io(path), std::optional<bool>(true));  // two full buffers went to the device
    for (std::size_t i = 3; i < parts.size(); ++i) f.write(parts[i]);
    f.finish();
    digest = f.sha256();
  }
  const std::vector<std::byte> expected = concatenated(parts);
  EXPECT_EQ(read_file(path), expected);
  EXPECT_EQ(digest, sha256_hex(expected));
}

// Full buffers are written behind the caller, on another thread: an error there must still
// reach the caller, naming the file, and leave no file. A file-size limit makes the kernel
// refuse the second buffer (EFBIG; SIGXFSZ ignored meanwhile).
TEST(OutputFile, AFailedWriteBehindIsThrownAndLeavesNoFile) {
  TempDir dir;
  const std::string folder = fs::canonical(dir.path()).string();
  if (!takes_direct_io(folder)) GTEST_SKIP() << folder << " refuses O_DIRECT; buffers are then written the same way";
  const std::string path = folder + "/limited.bin";
  rlimit old{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &old), 0);
  if (old.rlim_cur != RLIM_INFINITY && old.rlim_cur < (6u << 20)) GTEST_SKIP() << "the file-size limit is already below 6 MiB";
  const auto old_handler = std::signal(SIGXFSZ, SIG_IGN);
  rlimit limited = old;
  limited.rlim_cur = 6u << 20;
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &limited), 0);
  std::string message;
  try {
    OutputFile f(path);
    f.write(noise(12u << 20, 14));
    f.finish();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kIo);
    message = e.what();
  }
  ::setrlimit(RLIMIT_FSIZE, &old);
  std::signal(SIGXFSZ, old_handler);
  EXPECT_NE(message.find(path), std::string::npos) << "no error naming the file: '" << message << "'";
  EXPECT_FALSE(fs::exists(path));
}

TEST(OutputFile, AKernelCopyAfterDirectWritesContinuesThroughThePageCache) {
  TempDir dir;
  const std::string folder = fs::canonical(dir.path()).string();
  if (!takes_direct_io(folder)) GTEST_SKIP() << folder << " refuses O_DIRECT";
  const auto source = noise(2u << 20, 10);
  write_file(folder + "/src.bin", source);
  const auto head = noise((9u << 20) + 5, 11), tail = noise(5u << 20, 12);
  const std::string path = folder + "/mixed.bin";
  {
    OutputFile f(path);
    f.write(head);
    f.append_from_file(folder + "/src.bin", 17, source.size() - 17);
    EXPECT_EQ(open_with_direct_io(path), std::optional<bool>(false));
    f.write(tail);
    f.finish();
  }
  std::vector<std::byte> expected = head;
  expected.insert(expected.end(), source.begin() + 17, source.end());
  expected.insert(expected.end(), tail.begin(), tail.end());
  EXPECT_EQ(read_file(path), expected);
}

TEST(OutputFile, WhereDirectIoIsRefusedTheFileGoesThroughThePageCache) {
  // /dev/shm is tmpfs on Linux, which has no direct I/O.
  if (!fs::is_directory("/dev/shm") || takes_direct_io("/dev/shm")) GTEST_SKIP() << "no tmpfs at /dev/shm that refuses O_DIRECT";
  const std::string path = "/dev/shm/pwmerge-output-test-" + std::to_string(::getpid());
  const auto bytes = noise((9u << 20) + 77, 13);
  std::string digest;
  {
    OutputFile f(path);
    f.write(bytes);
    EXPECT_EQ(open_with_direct_io(path), std::optional<bool>(false));
    f.finish();
    digest = f.sha256();
  }
  EXPECT_EQ(read_file(path), bytes);
  EXPECT_EQ(digest, sha256_hex(bytes));
  fs::remove(path);
}

TEST(OutputFile, AppendPastTheEndOfTheSourceIsAnIoError) {
  TempDir dir;
  write_file(dir / "src.bin", noise(10, 5));
  expect_error(
      [&] {
        OutputFile f(dir / "dst.bin");
        f.append_from_file(dir / "src.bin", 4, 7);
      },
      ErrorCategory::kIo, dir / "src.bin");
  EXPECT_FALSE(fs::exists(dir / "dst.bin"));
  expect_error(
      [&] {
        OutputFile f(dir / "dst2.bin");
        f.append_from_file(dir / "missing.bin", 0, 1);
      },
      ErrorCategory::kIo, dir / "missing.bin");
  EXPECT_FALSE(fs::exists(dir / "dst2.bin"));
}

TEST(OutputFile, WriteTextFile) {
  TempDir dir;
  write_text_file(dir / "t.json", "{\n  \"a\": 1\n}\n");
  EXPECT_EQ(read_text(dir / "t.json"), "{\n  \"a\": 1\n}\n");
  write_text_file(dir / "empty", "");
  EXPECT_EQ(fs::file_size(dir / "empty"), 0u);
  EXPECT_THROW(write_text_file(dir / "t.json", "again"), Error);
  EXPECT_EQ(read_text(dir / "t.json"), "{\n  \"a\": 1\n}\n");
}

// ---------------------------------------------------------------------------------------------
// copy_file_verbatim.

TEST(CopyFileVerbatim, CopiesBytesExactly) {
  TempDir dir;
  const auto big = noise(3 * (1u << 20) + 17, 6);
  write_file(dir / "big.bin", big);
  copy_file_verbatim(dir / "big.bin", dir / "big.copy");
  EXPECT_EQ(read_file(dir / "big.copy"), big);

  write_file(dir / "small.txt", std::string("tiny\0file\n", 10));
  copy_file_verbatim(dir / "small.txt", dir / "small.copy");
  EXPECT_EQ(read_text(dir / "small.copy"), std::string("tiny\0file\n", 10));

  write_file(dir / "empty", std::string());
  copy_file_verbatim(dir / "empty", dir / "empty.copy");
  EXPECT_TRUE(fs::exists(dir / "empty.copy"));
  EXPECT_EQ(fs::file_size(dir / "empty.copy"), 0u);
}

TEST(CopyFileVerbatim, Errors) {
  TempDir dir;
  write_file(dir / "a", std::string("a"));
  write_file(dir / "b", std::string("b"));
  expect_error([&] { copy_file_verbatim(dir / "missing", dir / "c"); }, ErrorCategory::kIo, dir / "missing");
  EXPECT_FALSE(fs::exists(dir / "c"));
  expect_error([&] { copy_file_verbatim(dir / "a", dir / "b"); }, ErrorCategory::kIo, dir / "b");
  EXPECT_EQ(read_text(dir / "b"), "b");
}

// ---------------------------------------------------------------------------------------------
// StagedDirectory.

TEST(StagedDirectory, CommitPublishesTheStage) {
  TempDir dir;
  const std::string dest = dir / "out";
  {
    StagedDirectory stage(dest, false);
    EXPECT_EQ(stage.destination(), dest);
    // A hidden sibling of the destination (same filesystem).
    EXPECT_EQ(fs::path(stage.staging()).parent_path(), fs::path(dir.path()));
    EXPECT_EQ(fs::path(stage.staging()).filename().string().rfind(".out.", 0), 0u) << stage.staging();
    EXPECT_TRUE(fs::is_directory(stage.staging()));
    write_text_file(stage.path_for("model.safetensors"), "weights");
    write_text_file(stage.path_for("experiment_cfg/metadata.json"), "{}");
    EXPECT_FALSE(fs::exists(dest));
    stage.commit();
    EXPECT_FALSE(fs::exists(stage.staging()));
  }
  EXPECT_EQ(read_text(dest + "/model.safetensors"), "weights");
  EXPECT_EQ(read_text(dest + "/experiment_cfg/metadata.json"), "{}");
  EXPECT_EQ(entries_of(dir.path()), (std::vector<std::string>{"out"}));
}

TEST(StagedDirectory, WithoutCommitNothingAppearsAndTheStageIsGone) {
  TempDir dir;
  const std::string dest = dir / "out";
  std::string staging;
  {
    StagedDirectory stage(dest, false);
    staging = stage.staging();
    write_text_file(stage.path_for("a/b/c.txt"), "deep");
    EXPECT_TRUE(fs::exists(staging + "/a/b/c.txt"));
  }
  EXPECT_FALSE(fs::exists(dest));
  EXPECT_FALSE(fs::exists(staging));
  EXPECT_TRUE(entries_of(dir.path()).empty());
}

TEST(StagedDirectory, AnExceptionBeforeCommitLeavesNothing) {
  TempDir dir;
  try {
    StagedDirectory stage(dir / "out", false);
    write_text_file(stage.path_for("x"), "x");
    throw std::runtime_error("merge failed");
  } catch (const std::runtime_error&) {
  }
  EXPECT_TRUE(entries_of(dir.path()).empty());
}

TEST(StagedDirectory, RefusesAnExistingDestinationWithoutOverwrite) {
  TempDir dir;
  fs::create_directory(dir / "out");
  write_text_file(dir / "out/old.txt", "old");
  expect_error([&] { StagedDirectory stage(dir / "out", false); }, ErrorCategory::kUsage, dir / "out");
  // An existing file, or a dangling symlink, counts as existing too.
  write_text_file(dir / "file", "f");
  expect_error([&] { StagedDirectory stage(dir / "file", false); }, ErrorCategory::kUsage, "destination exists");
  fs::create_symlink(dir / "nowhere", dir / "link");
  expect_error([&] { StagedDirectory stage(dir / "link", false); }, ErrorCategory::kUsage, "destination exists");
  EXPECT_EQ(read_text(dir / "out/old.txt"), "old");
  EXPECT_EQ(entries_of(dir.path()), (std::vector<std::string>{"file", "link", "out"}));
}

TEST(StagedDirectory, OverwriteReplacesTheDestination) {
  TempDir dir;
  const std::string dest = dir / "out";
  fs::create_directories(dest + "/sub");
  write_text_file(dest + "/old.txt", "old");
  write_text_file(dest + "/sub/older.txt", "older");
  {
    StagedDirectory stage(dest, true);
    write_text_file(stage.path_for("new.txt"), "new");
    EXPECT_EQ(read_text(dest + "/old.txt"), "old");  // untouched until commit
    stage.commit();
  }
  EXPECT_EQ(entries_of(dest), (std::vector<std::string>{"new.txt"}));
  EXPECT_EQ(read_text(dest + "/new.txt"), "new");
  EXPECT_EQ(entries_of(dir.path()), (std::vector<std::string>{"out"}));  // previous output deleted
}

TEST(StagedDirectory, OverwriteWithoutCommitKeepsTheOldDestination) {
  TempDir dir;
  const std::string dest = dir / "out";
  fs::create_directory(dest);
  write_text_file(dest + "/old.txt", "old");
  {
    StagedDirectory stage(dest, true);
    write_text_file(stage.path_for("new.txt"), "new");
  }
  EXPECT_EQ(entries_of(dest), (std::vector<std::string>{"old.txt"}));
  EXPECT_EQ(entries_of(dir.path()), (std::vector<std::string>{"out"}));
}

TEST(StagedDirectory, OverwriteOfAMissingDestinationJustCreatesIt) {
  TempDir dir;
  {
    StagedDirectory stage(dir / "fresh", true);
    write_text_file(stage.path_for("f"), "1");
    stage.commit();
  }
  EXPECT_EQ(read_text(dir / "fresh/f"), "1");
}

TEST(StagedDirectory, DestinationThatAppearsWhileWritingIsNotReplaced) {
  TempDir dir;
  const std::string dest = dir / "out";
  {
    StagedDirectory stage(dest, false);
    write_text_file(stage.path_for("new.txt"), "new");
    fs::create_directory(dest);
    write_text_file(dest + "/theirs.txt", "theirs");
    expect_error([&] { stage.commit(); }, ErrorCategory::kUsage, dest);
  }
  EXPECT_EQ(entries_of(dest), (std::vector<std::string>{"theirs.txt"}));
  EXPECT_EQ(entries_of(dir.path()), (std::vector<std::string>{"out"}));
}

TEST(StagedDirectory, TrailingSlashAndMissingParent) {
  TempDir dir;
  {
    StagedDirectory stage(dir / "slashed//", false);
    EXPECT_EQ(stage.destination(), dir / "slashed");
    write_text_file(stage.path_for("f"), "x");
    stage.commit();
  }
  EXPECT_EQ(read_text(dir / "slashed/f"), "x");
  expect_error([&] { StagedDirectory stage(dir / "no/such/parent/out", false); }, ErrorCategory::kIo, "does not exist");
}

}  // namespace
}  // namespace pwmerge::test

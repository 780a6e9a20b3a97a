#include <pwmerge/formats/hash_cache.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/output.h>

#include "sha256_fd.h"
#include "unique_fd.h"

#include <cerrno>
#include <cstdint>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <fcntl.h>
#include <sys/stat.h>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

// A file's identity and the parts of its status that any write changes.
struct FileStatus {
  std::uint64_t device = 0, inode = 0, size = 0;
  std::int64_t mtime_ns = 0, ctime_ns = 0;
  bool operator==(const FileStatus&) const = default;

  Json to_json() const {
    return {{"device", device}, {"inode", inode}, {"size", size}, {"mtime_ns", mtime_ns}, {"ctime_ns", ctime_ns}};
  }
};

std::int64_t nanoseconds(const timespec& t) { return static_cast<std::int64_t>(t.tv_sec) * 1'000'000'000 + t.tv_nsec; }

FileStatus status_of(int fd, const std::string& path) {
  struct stat s {};
  if (::fstat(fd, &s) != 0) throw_error(ErrorCategory::kIo, path, std::string("cannot read its status: ") + std::strerror(errno));
  return {static_cast<std::uint64_t>(s.st_dev), static_cast<std::uint64_t>(s.st_ino), static_cast<std::uint64_t>(s.st_size),
          nanoseconds(s.st_mtim), nanoseconds(s.st_ctim)};
}

bool is_hex_digest(const std::string& s) {
  return s.size() == 64 && s.find_first_not_of("0123456789abcdef") == std::string::npos;
}

// The digest an entry records for exactly this status; empty when it records anything else.
std::string cached_digest(const std::string& entry_path, const FileStatus& now) {
  std::ifstream in(entry_path, std::ios::binary);
  if (!in) return {};
  std::stringstream text;
  text << in.rdbuf();
  const Json entry = Json::parse(text.str(), nullptr, /*allow_exceptions=*/false);
  if (!entry.is_object() || !entry.contains("status") || !entry.contains("sha256") || !entry["sha256"].is_string()) return {};
  if (entry["status"] != now.to_json()) return {};
  const std::string digest = entry["sha256"].get<std::string>();
  return is_hex_digest(digest) ? digest : std::string();
}

// Timestamps this recent may not have ticked since the last write (see the header).
bool old_enough(const FileStatus& s) {
  constexpr std::int64_t kSettled = 2'000'000'000;
  timespec now {};
  ::clock_gettime(CLOCK_REALTIME, &now);
  const std::int64_t newest = std::max(s.mtime_ns, s.ctime_ns);
  return nanoseconds(now) - newest > kSettled;
}

}  // namespace

HashCache::HashCache(std::string dir) : dir_(std::move(dir)) {
  std::error_code ec;
  if (fs::create_directories(dir_, ec); ec)
    throw_error(ErrorCategory::kIo, dir_, "cannot create the digest cache folder: " + ec.message());
  if (!fs::is_directory(dir_, ec)) throw_error(ErrorCategory::kIo, dir_, "the digest cache is not a folder");
  fs::permissions(dir_, fs::perms::owner_all, fs::perm_options::replace, ec);  // best effort: a shared folder may refuse
}

HashCache::Digest HashCache::digest(const std::string& path) const {
  const detail::UniqueFd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (fd.fd < 0) throw_error(ErrorCategory::kIo, path, std::string("cannot open for reading: ") + std::strerror(errno));
  const FileStatus before = status_of(fd.fd, path);
  const std::string entry = (fs::path(dir_) / (std::to_string(before.device) + "-" + std::to_string(before.inode) + ".json")).string();
  if (std::string digest = cached_digest(entry, before); !digest.empty()) return {std::move(digest), true};
  std::string digest = detail::sha256_fd(fd.fd, path);
  if (status_of(fd.fd, path) == before && old_enough(before)) {
    const Json record = {{"path", fs::absolute(path).lexically_normal().string()}, {"status", before.to_json()}, {"sha256", digest}};
    replace_text_file(entry, record.dump(2) + "\n");
  }
  return {std::move(digest), false};
}

}  // namespace pwmerge

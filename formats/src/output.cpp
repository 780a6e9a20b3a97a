#include <pwmerge/formats/output.h>

#include <pwmerge/cancel.h>
#include <pwmerge/error.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <future>
#include <vector>
#include <fcntl.h>
#include <stdlib.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include "unique_fd.h"

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

// Writes go through one aligned buffer of kBufferBytes and leave it whole, at offsets that are
// multiples of it: the sizes and addresses O_DIRECT asks for (kDirectAlign covers 512-byte and
// 4 KiB sectors).
constexpr std::size_t kDirectAlign = 4096;
constexpr std::size_t kBufferBytes = 4 << 20;
static_assert(kBufferBytes % kDirectAlign == 0);
constexpr std::size_t kParallelHashBytes = 4 << 20;

std::string errno_text() { return std::strerror(errno); }

void fsync_path(const std::string& path, bool directory) {
  const detail::UniqueFd fd(::open(path.c_str(), (directory ? O_RDONLY | O_DIRECTORY : O_RDONLY) | O_CLOEXEC));
  if (fd.fd < 0) throw_error(ErrorCategory::kIo, path, "cannot open to sync: " + errno_text());
  if (::fsync(fd.fd) != 0) throw_error(ErrorCategory::kIo, path, "fsync failed: " + errno_text());
}

}  // namespace

void OutputFile::FreeBuffer::operator()(std::byte* p) const { std::free(p); }

namespace {

std::byte* aligned_buffer() { return static_cast<std::byte*>(std::aligned_alloc(kDirectAlign, kBufferBytes)); }

}  // namespace

OutputFile::OutputFile(std::string path) : path_(std::move(path)), hasher_(std::make_unique<Sha256>()) {
  constexpr int kFlags = O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC;
  fd_ = ::open(path_.c_str(), kFlags | O_DIRECT, 0644);
  direct_ = fd_ >= 0;
  // EINVAL: the filesystem has no direct I/O (tmpfs, ext4 with data=journal); write through the
  // page cache there.
  if (fd_ < 0 && errno == EINVAL) fd_ = ::open(path_.c_str(), kFlags, 0644);
  if (fd_ < 0) throw_error(ErrorCategory::kIo, path_, "cannot create: " + errno_text());
  buffer_.reset(aligned_buffer());
  if (!buffer_) {
    ::close(fd_);
    ::unlink(path_.c_str());
    fd_ = -1;
    throw std::bad_alloc();
  }
}

OutputFile::~OutputFile() {
  if (in_flight_.valid()) in_flight_.wait();  // it reads spare_ and writes to fd_
  if (fd_ >= 0) ::close(fd_);
  if (!finished_) ::unlink(path_.c_str());
}

void OutputFile::wait_for_write() {
  if (in_flight_.valid()) in_flight_.get();
}

void OutputFile::write_behind() {
  wait_for_write();
  if (!spare_) {
    spare_.reset(aligned_buffer());
    if (!spare_) throw std::bad_alloc();
  }
  std::swap(buffer_, spare_);
  const std::size_t size = filled_;
  const std::uint64_t offset = on_disk_;
  on_disk_ += size;
  filled_ = 0;
  in_flight_ = std::async(std::launch::async, [this, size, offset] { write_at(spare_.get(), size, offset); });
}

void OutputFile::through_page_cache() {
  if (!direct_) return;
  const int flags = ::fcntl(fd_, F_GETFL);
  if (flags < 0 || ::fcntl(fd_, F_SETFL, flags & ~O_DIRECT) != 0) throw_error(ErrorCategory::kIo, path_, "cannot leave direct I/O: " + errno_text());
  direct_ = false;
}

void OutputFile::write_at(const std::byte* data, std::size_t size, std::uint64_t offset) {
  std::size_t done = 0;
  while (done < size) {
    const ssize_t n = ::pwrite(fd_, data + done, size - done, static_cast<off_t>(offset + done));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && errno == EINVAL && direct_) {
      // Opened for direct I/O but refused at the first write (some filesystems check only then).
      through_page_cache();
      continue;
    }
    if (n < 0) throw_error(ErrorCategory::kIo, path_, "write failed: " + errno_text());
    done += static_cast<std::size_t>(n);
  }
}

void OutputFile::write_at_end(const std::byte* data, std::size_t size) {
  wait_for_write();
  write_at(data, size, on_disk_);
  on_disk_ += size;
}

void OutputFile::flush_buffer() {
  wait_for_write();
  if (filled_ == 0) return;
  // A partial block can only go through the page cache; it is the end of the file or of the
  // part before a kernel copy, so nothing is written directly after it.
  if (filled_ % kDirectAlign != 0) through_page_cache();
  write_at_end(buffer_.get(), filled_);
  filled_ = 0;
}

void OutputFile::buffer(const std::byte* data, std::size_t size) {
  while (size > 0) {
    const std::size_t take = std::min(size, kBufferBytes - filled_);
    std::memcpy(buffer_.get() + filled_, data, take);
    filled_ += take;
    data += take;
    size -= take;
    if (filled_ == kBufferBytes) write_behind();
  }
}

void OutputFile::write(std::span<const std::byte> bytes) {
  PWM_ASSERT(fd_ >= 0);
  written_ += bytes.size();
  if (!hasher_ || bytes.size() < kParallelHashBytes) {
    if (hasher_) hasher_->update(bytes);
    buffer(bytes.data(), bytes.size());
    return;
  }
  // A large tensor: hashing it and writing it both only read `bytes`, so they overlap (bytes
  // still reach the hash in file order: everything before is hashed).
  std::future<void> hashing = std::async(std::launch::async, [this, bytes] { hasher_->update(bytes); });
  try {
    buffer(bytes.data(), bytes.size());
  } catch (...) {
    hashing.wait();
    throw;
  }
  hashing.get();
}

void OutputFile::write(std::string_view text) {
  write(std::span<const std::byte>(reinterpret_cast<const std::byte*>(text.data()), text.size()));
}

void OutputFile::append_from_file(const std::string& source_path, std::uint64_t offset, std::uint64_t length) {
  PWM_ASSERT(fd_ >= 0);
  flush_buffer();
  through_page_cache();  // the kernel's copy, and the rest of the file, go through the page cache
  hasher_.reset();       // the kernel copies these bytes; they are never seen here
  const detail::UniqueFd in(::open(source_path.c_str(), O_RDONLY | O_CLOEXEC));
  if (in.fd < 0) throw_error(ErrorCategory::kIo, source_path, "cannot open for reading: " + errno_text());
  auto in_offset = static_cast<off64_t>(offset);
  std::uint64_t left = length;
  bool fallback = false;
  // Bounded steps, so an interrupt stops a multi-GB copy within a fraction of a second.
  constexpr std::uint64_t kStep = 64ull << 20;
  while (left > 0 && !fallback) {
    throw_if_cancelled();
    auto out_offset = static_cast<off64_t>(on_disk_);
    const ssize_t n = ::copy_file_range(in.fd, &in_offset, fd_, &out_offset, std::min(left, kStep), 0);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && (errno == EXDEV || errno == ENOSYS || errno == EOPNOTSUPP || errno == EINVAL)) {
      fallback = true;
      break;
    }
    if (n < 0) throw_error(ErrorCategory::kIo, path_, "copy from " + source_path + " failed: " + errno_text());
    if (n == 0)
      throw_error(ErrorCategory::kIo, source_path,
                  "file ended before byte " + std::to_string(offset + length) + "; it changed during the merge");
    on_disk_ += static_cast<std::uint64_t>(n);
    left -= static_cast<std::uint64_t>(n);
  }
  while (left > 0) {
    throw_if_cancelled();
    const ssize_t n = ::pread(in.fd, buffer_.get(), std::min<std::uint64_t>(left, kBufferBytes), in_offset);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0)
      throw_error(ErrorCategory::kIo, source_path, n < 0 ? "read failed: " + errno_text() : "unexpected end of file; it changed during the merge");
    write_at_end(buffer_.get(), static_cast<std::size_t>(n));
    in_offset += n;
    left -= static_cast<std::uint64_t>(n);
  }
  written_ += length;
}

void OutputFile::finish() {
  PWM_ASSERT(fd_ >= 0);
  flush_buffer();
  if (::fsync(fd_) != 0) throw_error(ErrorCategory::kIo, path_, "fsync failed: " + errno_text());
  if (::close(fd_) != 0) {
    fd_ = -1;
    throw_error(ErrorCategory::kIo, path_, "close failed: " + errno_text());
  }
  fd_ = -1;
  finished_ = true;
  if (hasher_) digest_ = hasher_->hex_digest();
}

void write_text_file(const std::string& path, std::string_view text) { write_text_file_hashed(path, text); }

std::string write_text_file_hashed(const std::string& path, std::string_view text) {
  OutputFile file(path);
  file.write(text);
  file.finish();
  return file.sha256();
}

void copy_file_verbatim(const std::string& source, const std::string& destination) {
  std::error_code ec;
  const auto size = fs::file_size(source, ec);
  if (ec) throw_error(ErrorCategory::kIo, source, "cannot read size: " + ec.message());
  OutputFile out(destination);
  out.append_from_file(source, 0, size);
  out.finish();
}

namespace {
// Whether `inner` is `outer` or lies below it (both absolute and normalised).
bool is_within(const fs::path& inner, const fs::path& outer) {
  const fs::path rel = inner.lexically_relative(outer);
  return !rel.empty() && *rel.begin() != "..";
}
}  // namespace

void require_output_outside_inputs(const std::string& output, const std::vector<std::string>& inputs) {
  std::error_code ec;
  const fs::path out = fs::weakly_canonical(fs::absolute(output), ec);
  if (ec) throw_error(ErrorCategory::kIo, output, "cannot resolve the output path: " + ec.message());
  for (const auto& input : inputs) {
    if (input.empty()) continue;
    const fs::path in = fs::weakly_canonical(fs::absolute(input), ec);
    if (ec) continue;  // an input that does not resolve is refused where it is opened
    if (is_within(out, in))
      throw_error(ErrorCategory::kUsage, output,
                  out == in ? "is an input (" + input + "); choose another output" : "lies inside the input " + input + "; choose an output outside it");
    if (is_within(in, out))
      throw_error(ErrorCategory::kUsage, output, "contains the input " + input + "; replacing it would destroy that input");
  }
}

namespace {
// Removes the stages of earlier runs to this destination whose lock is free (their run is gone).
void remove_stale_stages(const fs::path& parent, const std::string& prefix) {
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(parent, ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind(prefix, 0) != 0 || !entry.is_directory(ec) || entry.is_symlink(ec)) continue;
    const detail::UniqueFd fd(::open(entry.path().c_str(), O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC));
    if (fd.fd < 0 || ::flock(fd.fd, LOCK_EX | LOCK_NB) != 0) continue;  // live: its run holds the lock
    std::error_code rm;
    fs::remove_all(entry.path(), rm);
  }
}
}  // namespace

StagedDirectory::StagedDirectory(std::string destination, bool overwrite)
    : destination_(std::move(destination)), overwrite_(overwrite) {
  while (destination_.size() > 1 && destination_.back() == '/') destination_.pop_back();
  std::error_code ec;
  if (fs::exists(fs::symlink_status(destination_, ec)) && !overwrite_)
    throw_error(ErrorCategory::kUsage, destination_, "destination exists; pass --force to replace it");
  const fs::path dest(destination_);
  fs::path parent = dest.parent_path();
  if (parent.empty()) parent = ".";
  if (!fs::is_directory(parent, ec))
    throw_error(ErrorCategory::kIo, destination_, "parent folder " + parent.string() + " does not exist");
  const std::string prefix = "." + dest.filename().string() + ".pwmerge-";
  remove_stale_stages(parent, prefix + "tmp-");
  // Created under a name no cleaner looks at, locked, then renamed: a stage is never visible
  // unlocked while its run lives.
  std::string pattern = (parent / (prefix + "new-XXXXXX")).string();
  if (::mkdtemp(pattern.data()) == nullptr)
    throw_error(ErrorCategory::kIo, destination_, "cannot create a staging folder beside it: " + errno_text());
  lock_fd_ = ::open(pattern.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (lock_fd_ < 0 || ::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    const std::string reason = errno_text();
    ::rmdir(pattern.c_str());
    throw_error(ErrorCategory::kIo, pattern, "cannot lock the staging folder: " + reason);
  }
  staging_ = (parent / (prefix + "tmp-" + pattern.substr(pattern.size() - 6))).string();
  if (::rename(pattern.c_str(), staging_.c_str()) != 0) {
    const std::string reason = errno_text();
    ::rmdir(pattern.c_str());
    throw_error(ErrorCategory::kIo, staging_, "cannot name the staging folder: " + reason);
  }
  // mkdtemp creates the folder 0700; the output must get the permissions of any new folder.
  const mode_t mask = ::umask(0);
  ::umask(mask);
  ::chmod(staging_.c_str(), 0777 & ~mask);
}

std::string staging_path_for(const std::string& destination) {
  const fs::path dest(destination);
  fs::path parent = dest.parent_path();
  if (parent.empty()) parent = ".";
  return (parent / ("." + dest.filename().string() + ".pwmerge-tmp-" + std::to_string(::getpid()))).string();
}

void rename_into_place(const std::string& staged, const std::string& destination, bool overwrite) {
  const unsigned flags = overwrite ? 0u : RENAME_NOREPLACE;
  if (::renameat2(AT_FDCWD, staged.c_str(), AT_FDCWD, destination.c_str(), flags) != 0) {
    const bool existed = errno == EEXIST;
    const std::string reason = errno_text();
    std::error_code ec;
    fs::remove(staged, ec);
    if (existed) throw_error(ErrorCategory::kUsage, destination, "destination exists; pass --force to replace it");
    throw_error(ErrorCategory::kIo, destination, "cannot move the output into place: " + reason);
  }
  fs::path parent = fs::path(destination).parent_path();
  fsync_path(parent.empty() ? "." : parent.string(), true);
}

StagedDirectory::~StagedDirectory() {
  if (!committed_) {
    std::error_code ec;
    fs::remove_all(staging_, ec);
  }
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

std::string StagedDirectory::path_for(const std::string& relative) {
  const fs::path p = fs::path(staging_) / relative;
  std::error_code ec;
  fs::create_directories(p.parent_path(), ec);
  if (ec) throw_error(ErrorCategory::kIo, p.parent_path().string(), "cannot create folder: " + ec.message());
  return p.string();
}

void StagedDirectory::commit() {
  PWM_ASSERT(!committed_);
  // Make the folder entries durable before the rename publishes them.
  std::vector<std::string> folders{staging_};
  for (const auto& entry : fs::recursive_directory_iterator(staging_))
    if (entry.is_directory()) folders.push_back(entry.path().string());
  for (auto it = folders.rbegin(); it != folders.rend(); ++it) fsync_path(*it, true);

  std::error_code ec;
  const bool exists = fs::exists(fs::symlink_status(destination_, ec));
  if (exists) {
    if (!overwrite_) throw_error(ErrorCategory::kUsage, destination_, "destination appeared while writing; refusing to replace it");
    if (::renameat2(AT_FDCWD, staging_.c_str(), AT_FDCWD, destination_.c_str(), RENAME_EXCHANGE) != 0)
      throw_error(ErrorCategory::kIo, destination_, "cannot swap in the new output: " + errno_text());
    committed_ = true;
    fs::remove_all(staging_, ec);  // now holds the previous destination
  } else {
    if (::renameat2(AT_FDCWD, staging_.c_str(), AT_FDCWD, destination_.c_str(), RENAME_NOREPLACE) != 0)
      throw_error(ErrorCategory::kIo, destination_, "cannot move the output into place: " + errno_text());
    committed_ = true;
  }
  fs::path parent = fs::path(destination_).parent_path();
  fsync_path(parent.empty() ? "." : parent.string(), true);
}

void replace_text_file(const std::string& path, std::string_view text) {
  const std::string staged = staging_path_for(path);
  write_text_file(staged, text);
  rename_into_place(staged, path, true);
}

}  // namespace pwmerge

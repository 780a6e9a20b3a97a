#include <pwmerge/formats/mapped_file.h>

#include <pwmerge/error.h>

#include <cerrno>
#include <cstring>
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include "unique_fd.h"

namespace pwmerge {
namespace {

using Fd = detail::UniqueFd;

std::string errno_text() { return std::strerror(errno); }

// Opens `path` read-only and checks that it is a regular file; returns its size.
std::size_t open_regular_file(const std::string& path, Fd& file) {
  file.fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (file.fd < 0) throw_error(ErrorCategory::kIo, path, "cannot open for reading: " + errno_text());
  struct stat st {};
  if (::fstat(file.fd, &st) != 0) throw_error(ErrorCategory::kIo, path, "cannot stat: " + errno_text());
  if (!S_ISREG(st.st_mode)) throw_error(ErrorCategory::kIo, path, "is not a regular file");
  return static_cast<std::size_t>(st.st_size);
}

}  // namespace

MappedFile::MappedFile(std::string path, int fd, const std::byte* data, std::size_t size)
    : path_(std::move(path)), fd_(fd), data_(data), size_(size) {}

MappedFile::~MappedFile() {
  if (size_ > 0) ::munmap(const_cast<std::byte*>(data_), size_);
  if (fd_ >= 0) ::close(fd_);
}

void MappedFile::read_into(std::size_t offset, std::span<std::byte> out) const {
  PWM_ASSERT(offset <= size_ && out.size() <= size_ - offset);
  std::size_t done = 0;
  while (done < out.size()) {
    const ssize_t n = ::pread(fd_, out.data() + done, out.size() - done, static_cast<off_t>(offset + done));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw_error(ErrorCategory::kIo, path_, "read at byte " + std::to_string(offset + done) + " failed: " + (n < 0 ? errno_text() : "the file shrank; it changed during the run"));
    done += static_cast<std::size_t>(n);
  }
}

std::shared_ptr<const MappedFile> MappedFile::open(const std::string& path) {
  Fd file;
  const std::size_t size = open_regular_file(path, file);
  const std::byte* data = nullptr;
  if (size > 0) {
    void* p = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE, file.fd, 0);
    if (p == MAP_FAILED) throw_error(ErrorCategory::kIo, path, "cannot mmap " + std::to_string(size) + " bytes: " + errno_text());
    data = static_cast<const std::byte*>(p);
  }
  auto mapped = std::shared_ptr<const MappedFile>(new MappedFile(path, file.fd, data, size));
  file.fd = -1;  // owned by the mapping now
  return mapped;
}

void MappedFile::release(std::size_t offset, std::size_t length) const {
  if (size_ == 0 || offset >= size_) return;
  const std::size_t page = static_cast<std::size_t>(::sysconf(_SC_PAGESIZE));
  const std::size_t begin = (offset + page - 1) / page * page;
  const std::size_t end = std::min(size_, offset + length) / page * page;
  if (end > begin) ::madvise(const_cast<std::byte*>(data_) + begin, end - begin, MADV_DONTNEED);
}

std::string read_small_file(const std::string& path, std::size_t max_bytes) {
  Fd file;
  const std::size_t size = open_regular_file(path, file);
  if (size > max_bytes)
    throw_error(ErrorCategory::kFormat, path,
                "file is " + std::to_string(size) + " bytes, more than the limit of " +
                    std::to_string(max_bytes));
  std::string text(size, '\0');
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::read(file.fd, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw_error(ErrorCategory::kIo, path, "read failed: " + errno_text());
    if (n == 0) throw_error(ErrorCategory::kIo, path, "file shrank while reading");
    done += static_cast<std::size_t>(n);
  }
  return text;
}

}  // namespace pwmerge

// pwmerge/formats/mapped_file.h — a read-only memory map of a whole file.
//
// Contract
//  * open() maps the file PROT_READ / MAP_PRIVATE after opening it O_RDONLY: pwmerge never
//    modifies its inputs. An empty file is valid and yields an empty span.
//  * The mapping is owned by the MappedFile and shared through std::shared_ptr: every view
//    handed out (spans into bytes()) must be kept together with the shared_ptr that owns it.
//  * Throws pwmerge::Error (kIo) naming the path and the errno text on failure.
#pragma once

#include <cstddef>
#include <memory>
#include <span>
#include <string>

namespace pwmerge {

class MappedFile {
 public:
  static std::shared_ptr<const MappedFile> open(const std::string& path);
  ~MappedFile();
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;

  std::span<const std::byte> bytes() const { return {data_, size_}; }
  std::size_t size() const { return size_; }
  const std::string& path() const { return path_; }

  // Copies [offset, offset + out.size()) into `out` with pread: for data read once into a
  // buffer anyway, this skips a page fault per 4 KiB of the mapping (kIo on failure).
  void read_into(std::size_t offset, std::span<std::byte> out) const;
  // Drops the pages wholly inside [offset, offset+length) from this process (they stay in the
  // page cache), so streaming through a large file does not grow the resident set. Views of
  // the range stay valid: a later read simply faults the pages back in.
  void release(std::size_t offset, std::size_t length) const;

 private:
  MappedFile(std::string path, int fd, const std::byte* data, std::size_t size);
  std::string path_;
  int fd_;  // kept open (read-only) for read_into
  const std::byte* data_;
  std::size_t size_;
};

// Reads a small whole file (a JSON side file) into memory, refusing files above `max_bytes`.
std::string read_small_file(const std::string& path, std::size_t max_bytes);

}  // namespace pwmerge

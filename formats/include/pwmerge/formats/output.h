// pwmerge/formats/output.h — files and folders that appear atomically or not at all.
//
// Contract
//  * OutputFile writes a new file with checked writes (short writes retried, errors thrown as
//    kIo naming the path), and fsyncs it in finish(). A file not finished is removed by the
//    destructor. It hashes what it writes on the way (SHA-256), so a manifest needs no second
//    pass over the file; sha256() is empty when part of the file was copied in the kernel.
//  * Written bytes go to the device by direct I/O (O_DIRECT, from an aligned 4 MiB buffer)
//    where the filesystem allows it: copying a checkpoint into the page cache cost more CPU
//    than the disk took to write it, and a sweep writes ten. A full buffer is written behind,
//    on a thread of its own, while the caller fills the other one (one write in flight, in
//    file order); its error is thrown by the next call that writes, or by finish(). The last partial block, and
//    everything from a kernel copy (append_from_file) on, go through the page cache; so does
//    the whole file where direct I/O is refused (tmpfs, for one). The bytes are the same.
//  * StagedDirectory stages a whole output folder in a hidden sibling of the destination
//    (same filesystem, so the final rename is atomic). commit() fsyncs every staged folder and
//    renames the stage into place; with `overwrite`, an existing destination is swapped out
//    atomically (renameat2 RENAME_EXCHANGE) and then deleted. Without commit() the destructor
//    deletes the stage: an interrupted or failed run leaves the destination as it was.
//  * The constructor refuses an existing destination unless `overwrite` (kUsage).
//  * Each stage is locked (flock on its folder) while its run lives. A run killed outright
//    (SIGKILL, power loss) leaves its stage behind, unlocked: the next run to the same
//    destination removes every stage whose lock it can take, and never a live one.
#pragma once

#include <pwmerge/formats/sha256.h>

#include <cstdint>
#include <future>
#include <memory>
#include <span>
#include <string>
#include <vector>

namespace pwmerge {

class OutputFile {
 public:
  explicit OutputFile(std::string path);
  ~OutputFile();
  OutputFile(const OutputFile&) = delete;
  OutputFile& operator=(const OutputFile&) = delete;

  void write(std::span<const std::byte> bytes);
  void write(std::string_view text);
  // Appends `length` bytes of the file at `source_path` from `offset` (kernel copy where possible).
  void append_from_file(const std::string& source_path, std::uint64_t offset, std::uint64_t length);
  std::uint64_t bytes_written() const { return written_; }
  // Flushes, fsyncs and closes. Required for the file to survive.
  void finish();
  const std::string& path() const { return path_; }
  // Digest of the whole file after finish(); "" when append_from_file() was used.
  const std::string& sha256() const { return digest_; }

 private:
  struct FreeBuffer {
    void operator()(std::byte* p) const;
  };
  void buffer(const std::byte* data, std::size_t size);  // appends, writing each full buffer
  void flush_buffer();                                   // writes what the buffer holds
  void write_behind();     // hands the full buffer to a background write, takes the spare
  void wait_for_write();   // the background write done (its error rethrown)
  void write_at(const std::byte* data, std::size_t size, std::uint64_t offset);
  void write_at_end(const std::byte* data, std::size_t size);
  void through_page_cache();  // leaves direct I/O for the rest of the file
  std::string path_;
  std::unique_ptr<Sha256> hasher_;
  std::string digest_;
  int fd_ = -1;
  bool direct_ = false;
  std::uint64_t written_ = 0;  // bytes the caller gave, buffered or not
  std::uint64_t on_disk_ = 0;  // bytes written to the file: the offset the buffer starts at
  std::unique_ptr<std::byte[], FreeBuffer> buffer_;
  std::unique_ptr<std::byte[], FreeBuffer> spare_;  // the buffer being written behind
  std::future<void> in_flight_;                      // that write; fd_ and direct_ are its until done
  std::size_t filled_ = 0;
  bool finished_ = false;
};

// Writes `text` as a complete file (OutputFile + finish).
void write_text_file(const std::string& path, std::string_view text);
// Writes `text` as a complete file and returns its SHA-256.
std::string write_text_file_hashed(const std::string& path, std::string_view text);
// Writes `text` to a hidden sibling, fsyncs it and renames it onto `path` (replacing it): readers
// see the old file or the new one, never a part.
void replace_text_file(const std::string& path, std::string_view text);
// Copies a whole file byte for byte (copy_file_range, so a reflink or in-kernel copy where the
// filesystem supports it), then fsyncs the copy.
void copy_file_verbatim(const std::string& source, const std::string& destination);

// A hidden sibling path for staging a single output file ("DIR/.NAME.pwmerge-tmp-PID").
std::string staging_path_for(const std::string& destination);
// Renames a finished (fsynced) staged file onto `destination` and fsyncs the folder: without
// `overwrite` an existing destination is refused (kUsage) and left alone.
void rename_into_place(const std::string& staged, const std::string& destination, bool overwrite);

// Refuses an output that is, contains or lies inside any of `inputs` (files or folders),
// compared after resolving symbolic links, so no --force can replace or write into an input:
// kUsage naming both paths. The staging folder is a sibling of the output, so an output
// outside every input keeps its staging outside too, unless it sits directly beside an input
// folder's files, which then means the output is inside it.
void require_output_outside_inputs(const std::string& output, const std::vector<std::string>& inputs);

class StagedDirectory {
 public:
  StagedDirectory(std::string destination, bool overwrite);
  ~StagedDirectory();
  StagedDirectory(const StagedDirectory&) = delete;
  StagedDirectory& operator=(const StagedDirectory&) = delete;

  const std::string& destination() const { return destination_; }
  const std::string& staging() const { return staging_; }
  // Path inside the stage for `relative`; creates the parent folders.
  std::string path_for(const std::string& relative);
  void commit();

 private:
  std::string destination_;
  std::string staging_;
  int lock_fd_ = -1;  // flock held on the staging folder for the whole run
  bool overwrite_;
  bool committed_ = false;
};

}  // namespace pwmerge

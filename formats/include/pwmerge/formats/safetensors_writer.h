// pwmerge/formats/safetensors_writer.h — streaming safetensors writer.
//
// Contract
//  * The full list of tensors (name, dtype, shape) is declared up front, so the header is
//    written first and tensors then stream in one by one: the writer never holds a file in
//    memory, only its 1 MiB write buffer.
//  * The header is compact JSON with "__metadata__" first (default {"format":"pt"}), then the
//    tensors in file order, right-padded with spaces so the data buffer starts at a multiple
//    of 8 — the layout of the reference writer.
//  * File order is the caller's: reference_order() gives the reference writer's order (dtype
//    alignment descending, then name), the compiler keeps a base file's order.
//  * write_tensor() must be called in file order with exactly the declared byte size; a
//    mismatch is a bug (PWM_ASSERT). finish() checks that every tensor was written, fsyncs.
#pragma once

#include <pwmerge/formats/output.h>
#include <pwmerge/formats/safetensors.h>

#include <map>
#include <string>
#include <vector>

namespace pwmerge {

struct TensorPlan {
  std::string name;
  Dtype dtype;
  Shape shape;
  std::uint64_t byte_size() const;
};

// Sorts tensors as the reference writer lays them out.
std::vector<TensorPlan> reference_order(std::vector<TensorPlan> tensors);

// Size of the data buffer for these tensors (what an index's total_size counts).
std::uint64_t data_bytes(const std::vector<TensorPlan>& tensors);

class SafetensorsWriter {
 public:
  SafetensorsWriter(std::string path, std::vector<TensorPlan> tensors_in_file_order,
                    std::map<std::string, std::string> metadata = {{"format", "pt"}});

  // Next tensor in file order.
  void write_tensor(const std::string& name, std::span<const std::byte> bytes);
  // Next tensor in file order, copied from `source` (same byte size) with pread in bounded
  // chunks, never through its mapping: a source truncated meanwhile is a kIo error naming it,
  // not a SIGBUS, and an interrupt is seen between chunks.
  void copy_tensor(const std::string& name, const SafetensorsFile& source, const TensorInfo& tensor);
  void finish();
  // SHA-256 of the written file, after finish().
  const std::string& sha256() const { return file_.sha256(); }

  const std::vector<TensorPlan>& tensors() const { return tensors_; }

 private:
  const TensorPlan& expect(const std::string& name);
  std::vector<TensorPlan> tensors_;
  OutputFile file_;
  std::size_t next_ = 0;
};

}  // namespace pwmerge

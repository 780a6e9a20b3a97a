// Test helpers: temporary folders, hand-made safetensors images, small tensors.
#pragma once

#include <pwmerge/formats/safetensors_writer.h>

#include <Eigen/Dense>

#include <pwmerge/error.h>

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace pwmerge::test {

// A fresh folder under the system temp dir, deleted (recursively) on destruction.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }
  std::string operator/(const std::string& relative) const { return path_ + "/" + relative; }

 private:
  std::string path_;
};

// A safetensors image from a raw header text and data buffer: 8-byte LE length + header + data.
std::vector<std::byte> safetensors_image(const std::string& header_json, const std::vector<std::byte>& data);

struct NamedTensor {
  std::string name;
  Dtype dtype;
  Shape shape;
  std::vector<std::byte> bytes;
};
NamedTensor f32_tensor(const std::string& name, const Shape& shape, const std::vector<float>& values);
NamedTensor matrix_tensor(const std::string& name, const Eigen::MatrixXd& m, Dtype dtype = Dtype::kF32);

// Writes tensors with the library's writer, in the reference order.
void write_safetensors(const std::string& path, const std::vector<NamedTensor>& tensors);
void write_file(const std::string& path, const std::vector<std::byte>& bytes);
void write_file(const std::string& path, const std::string& text);
std::vector<std::byte> read_file(const std::string& path);
std::string read_text(const std::string& path);  // the file's bytes as a string
// How many times `what` occurs in `text` (overlapping occurrences counted).
std::size_t count_of(const std::string& text, const std::string& what);

// Reads a floating tensor of a file as a double matrix (rows = shape[0]).
Eigen::MatrixXd read_matrix(const SafetensorsFile& file, const std::string& name);

// Deterministic pseudo-random matrix for tests (not std::normal_distribution: portable).
Eigen::MatrixXd random_matrix(Eigen::Index rows, Eigen::Index cols, std::uint64_t seed);

// What a call threw, if it threw a pwmerge::Error (anything else propagates and fails the test).
struct Caught {
  bool thrown = false;
  ErrorCategory category = ErrorCategory::kIo;
  std::string what;
  std::string tensor;
  std::string path;
};
Caught catch_error(const std::function<void()>& f);

// Runs the pwmerge CLI with `args`; returns the exit code and fills stdout/stderr.
int run_cli(const std::string& args, std::string* out = nullptr, std::string* err = nullptr);

// Every regular file of two folders, byte for byte (gtest expectations naming the file).
void expect_same_tree(const std::string& a, const std::string& b);
// Two outputs of one merge written to different folders: every file byte for byte but
// pwmerge.json, which must be equal but for its recipe point, whose paths (relative to each
// output's folder) must name the same files.
void expect_same_output_elsewhere(const std::string& a, const std::string& b);

}  // namespace pwmerge::test

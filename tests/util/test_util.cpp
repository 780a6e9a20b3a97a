#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/json.h>

#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace pwmerge::test {
namespace fs = std::filesystem;

TempDir::TempDir() {
  std::string pattern = (fs::temp_directory_path() / "pwmerge-test-XXXXXX").string();
  if (!::mkdtemp(pattern.data())) throw std::runtime_error("mkdtemp failed");
  path_ = pattern;
}
TempDir::~TempDir() {
  std::error_code ec;
  fs::remove_all(path_, ec);
}

std::vector<std::byte> safetensors_image(const std::string& header_json, const std::vector<std::byte>& data) {
  std::vector<std::byte> out(8);
  std::uint64_t n = header_json.size();
  for (int i = 0; i < 8; ++i) out[static_cast<std::size_t>(i)] = static_cast<std::byte>((n >> (8 * i)) & 0xFF);
  for (char c : header_json) out.push_back(static_cast<std::byte>(c));
  out.insert(out.end(), data.begin(), data.end());
  return out;
}

NamedTensor f32_tensor(const std::string& name, const Shape& shape, const std::vector<float>& values) {
  NamedTensor t{name, Dtype::kF32, shape, std::vector<std::byte>(values.size() * 4)};
  if (!values.empty()) std::memcpy(t.bytes.data(), values.data(), t.bytes.size());
  return t;
}

NamedTensor matrix_tensor(const std::string& name, const Eigen::MatrixXd& m, Dtype dtype) {
  const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> rowmajor = m.cast<float>();
  std::vector<float> values(rowmajor.data(), rowmajor.data() + rowmajor.size());
  NamedTensor t{name, dtype, {static_cast<std::uint64_t>(m.rows()), static_cast<std::uint64_t>(m.cols())}, {}};
  t.bytes.resize(values.size() * (dtype_bits(dtype) / 8));
  encode_from_float(dtype, values, t.bytes);
  return t;
}

void write_safetensors(const std::string& path, const std::vector<NamedTensor>& tensors) {
  std::vector<TensorPlan> plans;
  for (const auto& t : tensors) plans.push_back({t.name, t.dtype, t.shape});
  SafetensorsWriter writer(path, reference_order(plans));
  for (const auto& plan : writer.tensors())
    for (const auto& t : tensors)
      if (t.name == plan.name) writer.write_tensor(t.name, t.bytes);
  writer.finish();
}

void write_file(const std::string& path, const std::vector<std::byte>& bytes) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
}
void write_file(const std::string& path, const std::string& text) {
  write_file(path, std::vector<std::byte>(reinterpret_cast<const std::byte*>(text.data()),
                                          reinterpret_cast<const std::byte*>(text.data()) + text.size()));
}
std::vector<std::byte> read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::vector<char> raw((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  std::vector<std::byte> out(raw.size());
  if (!raw.empty()) std::memcpy(out.data(), raw.data(), raw.size());
  return out;
}

Eigen::MatrixXd read_matrix(const SafetensorsFile& file, const std::string& name) {
  const TensorInfo& t = file.at(name);
  const auto rows = static_cast<Eigen::Index>(t.shape.at(0));
  const auto cols = static_cast<Eigen::Index>(t.shape.size() > 1 ? t.numel() / t.shape[0] : 1);
  std::vector<double> values(t.numel());
  decode_to_double(t.dtype, file.data(t), values);
  return Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(values.data(), rows, cols);
}

Caught catch_error(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return {true, e.category(), e.what(), e.tensor(), e.path()};
  }
  return {};
}

Eigen::MatrixXd random_matrix(Eigen::Index rows, Eigen::Index cols, std::uint64_t seed) {
  Eigen::MatrixXd m(rows, cols);
  std::uint64_t s = seed * 0x9E3779B97F4A7C15ull + 1;
  for (Eigen::Index i = 0; i < m.size(); ++i) {
    s ^= s << 13; s ^= s >> 7; s ^= s << 17;
    m.data()[i] = static_cast<double>(s >> 11) / 9007199254740992.0 * 2.0 - 1.0;
  }
  return m;
}

#ifdef PWMERGE_CLI_PATH
int run_cli(const std::string& args, std::string* out, std::string* err) {
  static int counter = 0;
  const std::string base = (fs::temp_directory_path() / ("pwmerge-cli-" + std::to_string(::getpid()) + "-" + std::to_string(counter++))).string();
  const std::string cmd = std::string(PWMERGE_CLI_PATH) + " " + args + " >" + base + ".out 2>" + base + ".err";
  const int status = std::system(cmd.c_str());
  auto slurp = [](const std::string& p) {
    std::ifstream f(p);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
  };
  if (out) *out = slurp(base + ".out");
  if (err) *err = slurp(base + ".err");
  std::error_code ec;
  fs::remove(base + ".out", ec);
  fs::remove(base + ".err", ec);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128;
}
#endif

std::string read_text(const std::string& path) {
  const auto bytes = read_file(path);
  return std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size());
}

std::size_t count_of(const std::string& text, const std::string& what) {
  std::size_t n = 0;
  for (std::size_t at = text.find(what); at != std::string::npos; at = text.find(what, at + 1)) ++n;
  return n;
}

void expect_same_tree(const std::string& a, const std::string& b) {
  const auto files = regular_files_below(a);
  ASSERT_EQ(files, regular_files_below(b)) << a << " vs " << b;
  for (const auto& f : files) EXPECT_TRUE(read_file(a + "/" + f) == read_file(b + "/" + f)) << f << " differs between " << a << " and " << b;
}

void expect_same_output_elsewhere(const std::string& a, const std::string& b) {
  namespace fs = std::filesystem;
  const auto files = regular_files_below(a);
  ASSERT_EQ(files, regular_files_below(b)) << a << " vs " << b;
  for (const auto& f : files) {
    if (fs::path(f).filename() != "pwmerge.json") {
      EXPECT_TRUE(read_file(a + "/" + f) == read_file(b + "/" + f)) << f << " differs between " << a << " and " << b;
      continue;
    }
    const fs::path fa = fs::path(a) / f, fb = fs::path(b) / f;
    InputJson ma = read_json_file(fa.string()), mb = read_json_file(fb.string());
    InputJson ra = ma["recipe"], rb = mb["recipe"];
    ma.erase("recipe");
    mb.erase("recipe");
    EXPECT_EQ(ma, mb) << f;
    const auto same_file = [&](const InputJson& x, const InputJson& y) {
      EXPECT_TRUE(fs::equivalent(fa.parent_path() / x.get<std::string>(), fb.parent_path() / y.get<std::string>())) << x << " vs " << y;
    };
    for (const char* key : {"base", "calibration"})
      if (ra.contains(key) || rb.contains(key)) {
        same_file(ra[key], rb[key]);
        ra.erase(key);
        rb.erase(key);
      }
    ASSERT_EQ(ra["experts"].size(), rb["experts"].size());
    for (std::size_t i = 0; i < ra["experts"].size(); ++i) {
      same_file(ra["experts"][i]["path"], rb["experts"][i]["path"]);
      ra["experts"][i].erase("path");
      rb["experts"][i].erase("path");
    }
    EXPECT_EQ(ra, rb) << f << ": the recipe points differ in more than where they were written";
  }
}

}  // namespace pwmerge::test

// Calibration files: raw names resolved against the schema (dots in module and expert names),
// shapes, dtypes and values never trusted, statistics files and their metadata.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/calibration.h>
#include <pwmerge/formats/json.h>

#include <gtest/gtest.h>

#include <cstring>
#include <limits>

namespace pwmerge::test {
namespace {

CalibrationSchema schema() {
  CalibrationSchema s;
  s.module_widths = {{"blk.0.to_k", 4}, {"blk.0.to_k.inner", 3}, {"blk.1.ff", 5}};
  s.experts = {"expert-00", "inner.expert-00", "v1.2"};
  return s;
}

NamedTensor i64_tensor(const std::string& name, const Shape& shape, std::int64_t value) {
  NamedTensor t{name, Dtype::kI64, shape, std::vector<std::byte>(8)};
  std::memcpy(t.bytes.data(), &value, 8);
  return t;
}

void write_with_metadata(const std::string& path, const std::vector<NamedTensor>& tensors, const std::map<std::string, std::string>& meta) {
  std::vector<TensorPlan> plans;
  for (const auto& t : tensors) plans.push_back({t.name, t.dtype, t.shape});
  SafetensorsWriter writer(path, reference_order(plans), meta);
  for (const auto& p : writer.tensors())
    for (const auto& t : tensors)
      if (t.name == p.name) writer.write_tensor(t.name, t.bytes);
  writer.finish();
}

Caught open_error(const std::string& path) {
  return catch_error([&] { CalibrationFile::open(path, schema()); });
}

TEST(CalibrationRaw, NamesWithDotsResolveToTheirModuleAndExpert) {
  TempDir dir;
  const Eigen::MatrixXd x = random_matrix(6, 4, 1);
  write_safetensors(dir / "raw.safetensors", {matrix_tensor("calib.blk.0.to_k.expert-00", x),
                                              matrix_tensor("calib.blk.0.to_k.v1.2", random_matrix(2, 4, 2), Dtype::kBF16),
                                              matrix_tensor("calib.blk.0.to_k.inner.v1.2", random_matrix(3, 3, 3), Dtype::kF16)});
  const CalibrationFile f = CalibrationFile::open(dir / "raw.safetensors", schema());
  ASSERT_EQ(f.kind(), CalibrationKind::kRaw);
  ASSERT_EQ(f.raw().size(), 3u);
  std::map<std::string, std::pair<std::string, std::size_t>> got;
  for (const auto& t : f.raw()) got[t.tensor->name] = {t.module, t.expert};
  EXPECT_EQ(got["calib.blk.0.to_k.expert-00"], (std::pair<std::string, std::size_t>{"blk.0.to_k", 0}));
  EXPECT_EQ(got["calib.blk.0.to_k.v1.2"], (std::pair<std::string, std::size_t>{"blk.0.to_k", 2}));
  EXPECT_EQ(got["calib.blk.0.to_k.inner.v1.2"], (std::pair<std::string, std::size_t>{"blk.0.to_k.inner", 2}));
  // Rows read in chunks equal the matrix (f32 rounding of the writer).
  for (const auto& t : f.raw()) {
    if (t.tensor->name != "calib.blk.0.to_k.expert-00") continue;
    std::vector<double> rows(2 * 4);
    f.read_rows(t, 3, rows);
    for (int i = 0; i < 2; ++i)
      for (int j = 0; j < 4; ++j) EXPECT_EQ(rows[static_cast<std::size_t>(4 * i + j)], static_cast<double>(static_cast<float>(x(3 + i, j))));
  }
}

TEST(CalibrationRaw, AnAmbiguousNameIsRefused) {
  TempDir dir;
  // "blk.0.to_k" + "inner.expert-00" and "blk.0.to_k.inner" + "expert-00" both spell it.
  write_safetensors(dir / "a.safetensors", {matrix_tensor("calib.blk.0.to_k.inner.expert-00", random_matrix(2, 4, 1))});
  const Caught c = open_error(dir / "a.safetensors");
  EXPECT_EQ(c.category, ErrorCategory::kFormat);
  EXPECT_NE(c.what.find("ambiguous"), std::string::npos) << c.what;
}

TEST(CalibrationRaw, BadTensorsAreErrorsNamingThem) {
  TempDir dir;
  struct Case {
    NamedTensor tensor;
    ErrorCategory category;
    std::string needle;
  };
  std::vector<Case> cases = {
      {matrix_tensor("calib.blk.9.to_k.expert-00", random_matrix(2, 4, 1)), ErrorCategory::kFormat, "unexpected tensor name"},
      {matrix_tensor("calib.blk.1.ff.expert-07", random_matrix(2, 5, 1)), ErrorCategory::kFormat, "unexpected tensor name"},
      {matrix_tensor("something.else", random_matrix(2, 5, 1)), ErrorCategory::kFormat, "unexpected tensor name"},
      {matrix_tensor("calib.blk.1.ff.expert-00", random_matrix(2, 4, 1)), ErrorCategory::kShape, "expected [tokens, 5]"},
      {f32_tensor("calib.blk.1.ff.expert-00", {10}, std::vector<float>(10, 1.0f)), ErrorCategory::kShape, "expected [tokens, 5]"},
      {f32_tensor("calib.blk.1.ff.expert-00", {0, 5}, {}), ErrorCategory::kShape, "zero tokens"},
      {i64_tensor("calib.blk.1.ff.expert-00", {1, 1}, 3), ErrorCategory::kDtype, "expected F32, F16, BF16 or F64"},
  };
  for (const auto& c : cases) {
    write_safetensors(dir / "bad.safetensors", {c.tensor});
    const Caught e = open_error(dir / "bad.safetensors");
    EXPECT_EQ(e.category, c.category) << c.tensor.name << ": " << e.what;
    EXPECT_EQ(e.tensor, c.tensor.name) << e.what;
    EXPECT_NE(e.what.find(c.needle), std::string::npos) << e.what;
    std::filesystem::remove(dir / "bad.safetensors");
  }
}

TEST(CalibrationRaw, NonFiniteValuesAreRefusedNamingTensorAndRow) {
  TempDir dir;
  for (const double bad : {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity()}) {
    Eigen::MatrixXd x = random_matrix(9, 5, 1);
    x(7, 3) = bad;
    write_safetensors(dir / "nan.safetensors", {matrix_tensor("calib.blk.1.ff.expert-00", x, Dtype::kBF16)});
    const CalibrationFile f = CalibrationFile::open(dir / "nan.safetensors", schema());  // values are not read at open
    std::vector<double> rows(5 * 4);
    EXPECT_FALSE(catch_error([&] { f.read_rows(f.raw()[0], 0, rows); }).thrown) << "rows 0-3 are finite";
    const Caught c = catch_error([&] { f.read_rows(f.raw()[0], 5, rows); });
    EXPECT_EQ(c.category, ErrorCategory::kNumeric);
    EXPECT_EQ(c.tensor, "calib.blk.1.ff.expert-00");
    EXPECT_NE(c.what.find("row 7, column 3"), std::string::npos) << c.what;
    std::filesystem::remove(dir / "nan.safetensors");
  }
}

class CalibrationStats : public ::testing::Test {
 protected:
  std::map<std::string, std::string> meta() const {
    return {{"pwmerge.kind", "ssr-stats"},
            {"pwmerge.experts", Json({"expert-00", "v1.2"}).dump()},
            {"pwmerge.expert_sha256", Json({"aa", "bb"}).dump()},
            {"pwmerge.ranks", Json({{"blk.1.ff", 3}}).dump()}};
  }
  std::vector<NamedTensor> tensors(std::int64_t n = 12) const {
    return {matrix_tensor("ssr.blk.1.ff.G", Eigen::MatrixXd::Identity(3, 3), Dtype::kF64),
            matrix_tensor("ssr.blk.1.ff.Q", random_matrix(3, 3, 4), Dtype::kF64), i64_tensor("ssr.blk.1.ff.N", {}, n)};
  }
  TempDir dir_;
};

TEST_F(CalibrationStats, AValidFileExposesItsBindingAndValues) {
  write_with_metadata(dir_ / "s.safetensors", tensors(), meta());
  const CalibrationFile f = CalibrationFile::open(dir_ / "s.safetensors", schema());
  ASSERT_EQ(f.kind(), CalibrationKind::kStats);
  EXPECT_EQ(f.binding().experts, (std::vector<std::string>{"expert-00", "v1.2"}));
  EXPECT_EQ(f.binding().expert_sha256, (std::vector<std::string>{"aa", "bb"}));
  ASSERT_EQ(f.stats().size(), 1u);
  EXPECT_EQ(f.stats()[0].rank, 3u);
  EXPECT_EQ(f.read_count(*f.stats()[0].n), 12u);
  const std::vector<double> g = f.read_square(*f.stats()[0].g, 3);
  EXPECT_EQ(g, (std::vector<double>{1, 0, 0, 0, 1, 0, 0, 0, 1}));
}

TEST_F(CalibrationStats, BrokenFilesAreRefused) {
  struct Case {
    std::string what;
    std::vector<NamedTensor> tensors;
    std::map<std::string, std::string> meta;
    std::string needle;
  };
  auto without = [&](const std::string& key) {
    auto m = meta();
    m.erase(key);
    return m;
  };
  auto with = [&](const std::string& key, const std::string& value) {
    auto m = meta();
    m[key] = value;
    return m;
  };
  auto replace = [&](std::size_t i, NamedTensor t) {
    auto ts = tensors();
    ts[i] = std::move(t);
    return ts;
  };
  std::vector<NamedTensor> missing_q = tensors();
  missing_q.erase(missing_q.begin() + 1);
  std::vector<NamedTensor> mixed = tensors();
  mixed.push_back(matrix_tensor("calib.blk.1.ff.expert-00", random_matrix(2, 5, 1)));
  const std::vector<Case> cases = {
      {"no kind", tensors(), without("pwmerge.kind"), "pwmerge.kind"},
      {"raw kind", tensors(), with("pwmerge.kind", "ssr-raw"), "ssr-raw"},
      {"no experts", tensors(), without("pwmerge.experts"), "pwmerge.experts"},
      {"digest count", tensors(), with("pwmerge.expert_sha256", Json({"aa"}).dump()), "1 digests"},
      {"experts not a list", tensors(), with("pwmerge.experts", "{}"), "JSON array"},
      {"no ranks", tensors(), without("pwmerge.ranks"), "pwmerge.ranks"},
      {"rank of another module", tensors(), with("pwmerge.ranks", Json({{"blk.1.ff", 3}, {"blk.0.to_k", 2}}).dump()), "no statistics"},
      {"G shape", replace(0, matrix_tensor("ssr.blk.1.ff.G", Eigen::MatrixXd::Identity(2, 2), Dtype::kF64)), meta(), "expected [3, 3]"},
      {"Q dtype", replace(1, matrix_tensor("ssr.blk.1.ff.Q", random_matrix(3, 3, 4), Dtype::kF32)), meta(), "expected F64"},
      {"N dtype", replace(2, matrix_tensor("ssr.blk.1.ff.N", Eigen::MatrixXd::Ones(1, 1), Dtype::kF64)), meta(), "I64 token count"},
      {"missing Q", missing_q, meta(), "lacks one of"},
      {"unknown part", replace(2, i64_tensor("ssr.blk.1.ff.M", {}, 3)), meta(), "unexpected tensor name"},
      {"unknown module", replace(2, i64_tensor("ssr.blk.7.ff.N", {}, 3)), meta(), "unexpected tensor name"},
      {"mixed kinds", mixed, meta(), "mixes raw inputs"},
  };
  for (const auto& c : cases) {
    write_with_metadata(dir_ / "bad.safetensors", c.tensors, c.meta);
    const Caught e = open_error(dir_ / "bad.safetensors");
    EXPECT_TRUE(e.thrown) << c.what;
    EXPECT_NE(e.what.find(c.needle), std::string::npos) << c.what << ": " << e.what;
    std::filesystem::remove(dir_ / "bad.safetensors");
  }
}

TEST_F(CalibrationStats, ZeroTokensAndNonFiniteStatisticsAreRefusedWhenRead) {
  write_with_metadata(dir_ / "z.safetensors", tensors(0), meta());
  const CalibrationFile f = CalibrationFile::open(dir_ / "z.safetensors", schema());
  const Caught zero = catch_error([&] { f.read_count(*f.stats()[0].n); });
  EXPECT_NE(zero.what.find("zero tokens"), std::string::npos) << zero.what;
  EXPECT_EQ(zero.tensor, "ssr.blk.1.ff.N");

  Eigen::MatrixXd g = Eigen::MatrixXd::Identity(3, 3);
  g(1, 2) = std::numeric_limits<double>::infinity();
  auto ts = tensors();
  ts[0] = matrix_tensor("ssr.blk.1.ff.G", g, Dtype::kF64);
  write_with_metadata(dir_ / "inf.safetensors", ts, meta());
  const CalibrationFile h = CalibrationFile::open(dir_ / "inf.safetensors", schema());
  const Caught inf = catch_error([&] { h.read_square(*h.stats()[0].g, 3); });
  EXPECT_EQ(inf.category, ErrorCategory::kNumeric);
  EXPECT_NE(inf.what.find("row 1, column 2"), std::string::npos) << inf.what;
}

TEST(CalibrationFileKinds, AFileWithoutCalibrationTensorsIsRefused) {
  TempDir dir;
  write_safetensors(dir / "empty.safetensors", {});
  EXPECT_NE(open_error(dir / "empty.safetensors").what.find("no calibration tensor"), std::string::npos);
  EXPECT_STREQ(calibration_kind_name(CalibrationKind::kStats), "stats");
}

}  // namespace
}  // namespace pwmerge::test

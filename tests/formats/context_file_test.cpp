// Tests of the routing context file: the three layouts (shared, per layer, batched with
// labels), decoding of one episode, and every inconsistency refused naming the tensor.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/context_file.h>

#include <gtest/gtest.h>

#include <cstring>
#include <numeric>

namespace pwmerge::test {
namespace {

std::vector<float> iota_values(std::size_t n, float start) {
  std::vector<float> v(n);
  std::iota(v.begin(), v.end(), start);
  return v;
}

NamedTensor bytes_tensor(const std::string& name, Dtype dtype, const Shape& shape, std::vector<std::byte> bytes) {
  return {name, dtype, shape, std::move(bytes)};
}

NamedTensor u8_tensor(const std::string& name, const Shape& shape, const std::vector<std::uint8_t>& v, Dtype dtype = Dtype::kU8) {
  std::vector<std::byte> b(v.size());
  std::memcpy(b.data(), v.data(), v.size());
  return bytes_tensor(name, dtype, shape, std::move(b));
}

NamedTensor i64_tensor(const std::string& name, const Shape& shape, const std::vector<std::int64_t>& v) {
  std::vector<std::byte> b(v.size() * 8);
  std::memcpy(b.data(), v.data(), b.size());
  return bytes_tensor(name, Dtype::kI64, shape, std::move(b));
}

class ContextFileTest : public ::testing::Test {
 protected:
  std::string write(const std::vector<NamedTensor>& tensors) {
    const std::string path = dir_ / ("ctx" + std::to_string(++count_) + ".safetensors");
    write_safetensors(path, tensors);
    return path;
  }
  Caught open_error(const std::vector<NamedTensor>& tensors) {
    const std::string path = write(tensors);
    return catch_error([&] { ContextFile::open(path); });
  }
  TempDir dir_;
  int count_ = 0;
};

TEST_F(ContextFileTest, SharedContextWithMask) {
  const ContextFile f = ContextFile::open(write({f32_tensor("context", {3, 4}, iota_values(12, 0)), u8_tensor("mask", {3}, {1, 0, 1})}));
  EXPECT_FALSE(f.batched());
  EXPECT_EQ(f.episodes(), 1u);
  EXPECT_EQ(f.tokens(), 3u);
  EXPECT_TRUE(f.shared());
  const EpisodeContext e = f.episode(0);
  ASSERT_TRUE(e.shared());
  EXPECT_EQ(e.layers.front().width, 4u);
  EXPECT_EQ(e.layers.front().values, iota_values(12, 0));
  EXPECT_EQ(e.mask, (std::vector<std::uint8_t>{1, 0, 1}));
  EXPECT_EQ(e.find("any.layer"), &e.layers.front());  // a shared context serves every layer
}

TEST_F(ContextFileTest, PerLayerContextsKeepTheirWidths) {
  const ContextFile f = ContextFile::open(write({f32_tensor("context.blk.1.to_k", {2, 3}, iota_values(6, 10)),
                                                 f32_tensor("context.blk.0.to_k", {2, 5}, iota_values(10, 0))}));
  EXPECT_EQ(f.layer_names(), (std::vector<std::string>{"blk.0.to_k", "blk.1.to_k"}));
  const EpisodeContext e = f.episode(0);
  EXPECT_FALSE(e.shared());
  EXPECT_TRUE(e.mask.empty());
  ASSERT_NE(e.find("blk.1.to_k"), nullptr);
  EXPECT_EQ(e.find("blk.1.to_k")->width, 3u);
  EXPECT_EQ(e.find("blk.1.to_k")->values, iota_values(6, 10));
  EXPECT_EQ(e.find("blk.2.to_k"), nullptr);
}

TEST_F(ContextFileTest, BatchedEpisodesDecodeOneAtATime) {
  // BF16 values: small integers are exact.
  std::vector<float> values = iota_values(2 * 3 * 2, 1);
  NamedTensor ctx = matrix_tensor("context", Eigen::Map<Eigen::Matrix<float, 12, 1>>(values.data()).cast<double>(), Dtype::kBF16);
  ctx.shape = {2, 3, 2};
  const ContextFile f = ContextFile::open(write({ctx, u8_tensor("mask", {2, 3}, {1, 1, 0, 1, 0, 0}, Dtype::kBOOL),
                                                 i64_tensor("labels", {2}, {4, 1})}));
  EXPECT_TRUE(f.batched());
  EXPECT_EQ(f.episodes(), 2u);
  ASSERT_TRUE(f.labels().has_value());
  EXPECT_EQ(*f.labels(), (std::vector<std::int64_t>{4, 1}));
  const EpisodeContext second = f.episode(1);
  EXPECT_EQ(second.layers.front().values, (std::vector<float>{7, 8, 9, 10, 11, 12}));
  EXPECT_EQ(second.mask, (std::vector<std::uint8_t>{1, 0, 0}));
}

TEST_F(ContextFileTest, InconsistentFilesAreRefusedNamingTheTensor) {
  const auto ctx = [](const std::string& name, const Shape& shape) {
    std::uint64_t n = 1;
    for (auto d : shape) n *= d;
    return f32_tensor(name, shape, std::vector<float>(n, 1.0f));
  };
  struct Case {
    const char* what;
    std::vector<NamedTensor> tensors;
    const char* tensor;
  };
  const std::vector<Case> cases = {
      {"no context", {u8_tensor("mask", {2}, {1, 1})}, ""},
      {"unexpected tensor", {ctx("context", {2, 3}), ctx("extra", {2, 3})}, "extra"},
      {"empty layer name", {ctx("context.", {2, 3})}, "context."},
      {"mixed shared and per layer", {ctx("context", {2, 3}), ctx("context.a", {2, 3})}, "context.a"},
      {"1-D context", {ctx("context", {6})}, "context"},
      {"different P", {ctx("context.a", {2, 3}), ctx("context.b", {3, 3})}, "context.b"},
      {"batched and not", {ctx("context.a", {1, 2, 3}), ctx("context.b", {2, 3})}, "context.b"},
      {"zero width", {ctx("context", {2, 0})}, "context"},
      {"zero tokens", {ctx("context", {0, 3})}, "context"},
      {"zero episodes", {ctx("context", {0, 2, 3})}, "context"},
      {"integer context", {i64_tensor("context", {1, 2}, {1, 2})}, "context"},
      {"mask of the wrong length", {ctx("context", {2, 3}), u8_tensor("mask", {3}, {1, 1, 1})}, "mask"},
      {"mask of the wrong dtype", {ctx("context", {2, 3}), ctx("mask", {2})}, "mask"},
      {"unbatched mask on a batch", {ctx("context", {2, 2, 3}), u8_tensor("mask", {2}, {1, 1})}, "mask"},
      {"labels without a batch", {ctx("context", {2, 3}), i64_tensor("labels", {1}, {0})}, "labels"},
      {"labels of the wrong dtype", {ctx("context", {2, 2, 3}), ctx("labels", {2})}, "labels"},
      {"labels of the wrong length", {ctx("context", {2, 2, 3}), i64_tensor("labels", {3}, {0, 0, 0})}, "labels"},
  };
  for (const auto& c : cases) {
    const Caught caught = open_error(c.tensors);
    EXPECT_TRUE(caught.thrown) << c.what;
    EXPECT_EQ(caught.category, ErrorCategory::kFormat) << c.what;
    EXPECT_EQ(caught.tensor, c.tensor) << c.what << ": " << caught.what;
    EXPECT_NE(caught.what.find("ctx"), std::string::npos) << c.what << ": the message names the file: " << caught.what;
  }
}

}  // namespace
}  // namespace pwmerge::test

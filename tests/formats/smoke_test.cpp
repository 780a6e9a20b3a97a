#include "util/test_util.h"

#include <pwmerge/formats/safetensors.h>

#include <gtest/gtest.h>

namespace pwmerge::test {
TEST(SafetensorsSmoke, WriteThenRead) {
  TempDir dir;
  write_safetensors(dir / "a.safetensors", {f32_tensor("x", {2, 2}, {1, 2, 3, 4})});
  const auto file = SafetensorsFile::open(dir / "a.safetensors");
  ASSERT_EQ(file.tensors().size(), 1u);
  EXPECT_EQ(read_matrix(file, "x")(1, 0), 3.0);
  EXPECT_EQ(file.data_start() % 8, 0u);
}
}  // namespace pwmerge::test

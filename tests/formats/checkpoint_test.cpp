// Checkpoint folders: sharded (index + shards) and single-file, and the index writer.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/checkpoint.h>

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

namespace pwmerge::test {
namespace {

const std::string kShard1 = "model-00001-of-00002.safetensors";
const std::string kShard2 = "model-00002-of-00002.safetensors";

// Shard 1: a [2,2] F32 (16 bytes), b [3] F32 (12 bytes). Shard 2: c [4] BF16 (8 bytes).
// Total data bytes: 36.
void write_two_shards(const TempDir& dir) {
  write_safetensors(dir / kShard1, {f32_tensor("a", {2, 2}, {1, 2, 3, 4}), f32_tensor("b", {3}, {5, 6, 7})});
  write_safetensors(dir / kShard2, {matrix_tensor("c", Eigen::MatrixXd::Constant(1, 4, 0.5), Dtype::kBF16)});
}

std::string index_json(const std::string& total_size, const std::string& weight_map, const std::string& extra = "") {
  return R"({"metadata":{"total_size":)" + total_size + "}," + extra + R"("weight_map":{)" + weight_map + "}}";
}

const std::string kGoodMap =
    R"("a":"model-00001-of-00002.safetensors","b":"model-00001-of-00002.safetensors",)"
    R"("c":"model-00002-of-00002.safetensors")";

// Opens `dir` expecting a kFormat error that contains every string of `expect`.
void expect_open_error(const TempDir& dir, const std::vector<std::string>& expect,
                       ErrorCategory category = ErrorCategory::kFormat) {
  try {
    (void)Checkpoint::open(dir.path());
    ADD_FAILURE() << "opened";
  } catch (const Error& e) {
    const std::string what = e.what();
    EXPECT_EQ(e.category(), category) << what;
    for (const auto& s : expect) EXPECT_NE(what.find(s), std::string::npos) << "expected \"" << s << "\" in: " << what;
    EXPECT_EQ(what.find('\n'), std::string::npos) << what;
  }
}

TEST(Checkpoint, ShardNames) {
  EXPECT_EQ(shard_file_name(1, 3), "model-00001-of-00003.safetensors");
  EXPECT_EQ(shard_file_name(12, 120), "model-00012-of-00120.safetensors");
  EXPECT_EQ(shard_file_name(99999, 99999), "model-99999-of-99999.safetensors");
}

TEST(Checkpoint, ShardedFolderFindsEveryTensorInItsShard) {
  TempDir dir;
  write_two_shards(dir);
  // The map lists shard 2 first; shards are still ordered by file name.
  write_file(dir / "model.safetensors.index.json",
             index_json("36", R"("c":"model-00002-of-00002.safetensors","a":"model-00001-of-00002.safetensors",)"
                              R"("b":"model-00001-of-00002.safetensors")"));
  write_file(dir / "config.json", std::string("{}"));
  const Checkpoint ckpt = Checkpoint::open(dir.path());
  EXPECT_TRUE(ckpt.sharded());
  EXPECT_EQ(ckpt.folder(), dir.path());
  EXPECT_EQ(ckpt.shard_names(), (std::vector<std::string>{kShard1, kShard2}));
  ASSERT_EQ(ckpt.shards().size(), 2u);
  EXPECT_EQ(ckpt.tensor_count(), 3u);
  EXPECT_EQ(ckpt.shards()[0].path(), dir / kShard1);

  const TensorLocation& a = ckpt.at("a");
  EXPECT_EQ(a.shard, 0u);
  EXPECT_EQ(a.tensor->name, "a");
  EXPECT_EQ(a.tensor->shape, (Shape{2, 2}));
  EXPECT_EQ(ckpt.at("b").shard, 0u);
  EXPECT_EQ(ckpt.at("c").shard, 1u);
  EXPECT_EQ(ckpt.at("c").tensor->dtype, Dtype::kBF16);

  const auto b = ckpt.data(ckpt.at("b"));
  ASSERT_EQ(b.size(), 12u);
  float v[3];
  std::memcpy(v, b.data(), 12);
  EXPECT_EQ(v[0], 5.0f);
  EXPECT_EQ(v[2], 7.0f);
  const auto c = ckpt.data(ckpt.at("c"));
  ASSERT_EQ(c.size(), 8u);
  EXPECT_EQ(static_cast<unsigned>(c[0]), 0x00u);  // 0.5 in bf16 = 0x3F00, little-endian
  EXPECT_EQ(static_cast<unsigned>(c[1]), 0x3Fu);
  EXPECT_EQ(ckpt.find("missing"), nullptr);
}

TEST(Checkpoint, SurvivesAMove) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json", index_json("36", kGoodMap));
  Checkpoint first = Checkpoint::open(dir.path());
  Checkpoint moved = std::move(first);
  EXPECT_EQ(moved.at("a").tensor->name, "a");
  EXPECT_EQ(moved.data(moved.at("a")).size(), 16u);
}

TEST(Checkpoint, AtNamesTheFolderAndTensor) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json", index_json("36", kGoodMap));
  const Checkpoint ckpt = Checkpoint::open(dir.path());
  try {
    (void)ckpt.at("not.there");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(dir.path()), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("not.there"), std::string::npos) << e.what();
  }
}

TEST(Checkpoint, UnknownIndexKeysAreIgnoredAndTotalSizeIsOptional) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json",
             std::string(R"({"format_version":2,"metadata":{"total_parameters":9,"total_size":36,"note":"x"},)"
                         R"("weight_map":{)") + kGoodMap + R"(},"extra":[1,{"a":null}]})");
  EXPECT_EQ(Checkpoint::open(dir.path()).tensor_count(), 3u);
  std::filesystem::remove(dir / "model.safetensors.index.json");
  write_file(dir / "model.safetensors.index.json", R"({"metadata":{},"weight_map":{)" + kGoodMap + "}}");
  EXPECT_EQ(Checkpoint::open(dir.path()).tensor_count(), 3u);
  std::filesystem::remove(dir / "model.safetensors.index.json");
  write_file(dir / "model.safetensors.index.json", R"({"weight_map":{)" + kGoodMap + "}}");
  EXPECT_EQ(Checkpoint::open(dir.path()).tensor_count(), 3u);
}

TEST(Checkpoint, IndexListsAMissingShard) {
  TempDir dir;
  write_two_shards(dir);
  std::filesystem::remove(dir / kShard2);
  write_file(dir / "model.safetensors.index.json", index_json("36", kGoodMap));
  expect_open_error(dir, {"model.safetensors.index.json", "lists shard '" + kShard2 + "', which does not exist"});
}

TEST(Checkpoint, TensorInTheWrongShard) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json",
             index_json("36", R"("a":"model-00002-of-00002.safetensors","b":"model-00001-of-00002.safetensors",)"
                              R"("c":"model-00002-of-00002.safetensors")"));
  expect_open_error(dir, {"model.safetensors.index.json", "tensor 'a'", kShard2, "does not hold it"});
}

TEST(Checkpoint, TensorInAShardButNotInTheWeightMap) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json",
             index_json("36", R"("a":"model-00001-of-00002.safetensors","c":"model-00002-of-00002.safetensors")"));
  expect_open_error(dir, {dir / kShard1, "tensor 'b'", "does not list it"});
}

TEST(Checkpoint, ShardNotMentionedByTheIndexIsNotRead) {
  // A stray shard file that the index never names is not part of the checkpoint.
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json",
             index_json("28", R"("a":"model-00001-of-00002.safetensors","b":"model-00001-of-00002.safetensors")"));
  const Checkpoint ckpt = Checkpoint::open(dir.path());
  EXPECT_EQ(ckpt.shard_names(), (std::vector<std::string>{kShard1}));
  EXPECT_EQ(ckpt.find("c"), nullptr);
}

TEST(Checkpoint, TotalSizeMustMatchTheDataBytes) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json", index_json("37", kGoodMap));
  expect_open_error(dir, {"model.safetensors.index.json", "total_size is 37", "hold 36 data bytes"});
}

TEST(Checkpoint, TotalSizeCountsDataNotFileBytes) {
  TempDir dir;
  write_two_shards(dir);
  const auto file_bytes = std::filesystem::file_size(dir / kShard1) + std::filesystem::file_size(dir / kShard2);
  write_file(dir / "model.safetensors.index.json", index_json(std::to_string(file_bytes), kGoodMap));
  expect_open_error(dir, {"total_size is " + std::to_string(file_bytes)});
}

TEST(Checkpoint, TotalSizeMustBeAnInteger) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json", index_json("36.0", kGoodMap));
  expect_open_error(dir, {"metadata.total_size", "non-negative integer"});
}

TEST(Checkpoint, ShardNamesMustBePlainFileNames) {
  for (const std::string bad : {"sub/model-00001-of-00002.safetensors", "../model-00001-of-00002.safetensors", "/etc/passwd",
                                 "..", ".", ""}) {
    TempDir dir;
    write_two_shards(dir);
    write_file(dir / "model.safetensors.index.json",
               index_json("36", R"("a":")" + bad + R"(","b":"model-00001-of-00002.safetensors",)"
                                R"("c":"model-00002-of-00002.safetensors")"));
    SCOPED_TRACE(bad);
    expect_open_error(dir, {"model.safetensors.index.json", "weight_map.a", "not a file in the folder"});
  }
}

TEST(Checkpoint, BadIndexStructure) {
  {
    TempDir dir;
    write_two_shards(dir);
    write_file(dir / "model.safetensors.index.json", std::string("[]"));
    expect_open_error(dir, {"index must be a JSON object"});
  }
  {
    TempDir dir;
    write_two_shards(dir);
    write_file(dir / "model.safetensors.index.json", std::string(R"({"metadata":{"total_size":36}})"));
    expect_open_error(dir, {"missing object field 'weight_map'"});
  }
  {
    TempDir dir;
    write_two_shards(dir);
    write_file(dir / "model.safetensors.index.json", std::string(R"({"weight_map":{"a":1}})"));
    expect_open_error(dir, {"weight_map.a", "must be a string"});
  }
  {
    // A tensor listed twice is a repeated key: refused by the strict JSON reader.
    TempDir dir;
    write_two_shards(dir);
    write_file(dir / "model.safetensors.index.json", index_json("36", kGoodMap + R"(,"a":"model-00001-of-00002.safetensors")"));
    expect_open_error(dir, {"repeats the key 'a'"});
  }
  {
    // A corrupt shard is reported with its own path.
    TempDir dir;
    write_two_shards(dir);
    write_file(dir / kShard2, std::string("garbage"));
    write_file(dir / "model.safetensors.index.json", index_json("36", kGoodMap));
    expect_open_error(dir, {dir / kShard2, "7 bytes"});
  }
}

TEST(Checkpoint, SingleFileWithoutIndex) {
  TempDir dir;
  write_safetensors(dir / "model.safetensors", {f32_tensor("w", {2}, {1, 2}), f32_tensor("v", {1}, {3})});
  // A stray shard-like file does not matter without an index.
  write_file(dir / kShard1, std::string("not read"));
  const Checkpoint ckpt = Checkpoint::open(dir.path());
  EXPECT_FALSE(ckpt.sharded());
  EXPECT_EQ(ckpt.shard_names(), (std::vector<std::string>{"model.safetensors"}));
  EXPECT_EQ(ckpt.tensor_count(), 2u);
  EXPECT_EQ(ckpt.at("v").shard, 0u);
  EXPECT_EQ(ckpt.data(ckpt.at("w")).size(), 8u);
}

TEST(Checkpoint, FolderWithNeitherIndexNorModelFile) {
  TempDir dir;
  write_file(dir / "config.json", std::string("{}"));
  write_safetensors(dir / "adapter_model.safetensors", {f32_tensor("w", {1}, {1})});
  expect_open_error(dir, {dir.path(), "holds neither model.safetensors.index.json nor model.safetensors"});
}

TEST(Checkpoint, NotAFolder) {
  TempDir dir;
  try {
    (void)Checkpoint::open(dir / "missing");
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kIo);
    EXPECT_NE(std::string(e.what()).find(dir / "missing"), std::string::npos);
  }
  write_file(dir / "file", std::string("x"));
  EXPECT_THROW((void)Checkpoint::open(dir / "file"), Error);
}

TEST(MakeIndexJson, SortedKeysIndentTwoAndTotalSize) {
  const std::string text = make_index_json(
      36, {{"c", kShard2}, {"b", kShard1}, {"a.weight", kShard1}, {"A", kShard2}});
  const std::string expected =
      "{\n"
      "  \"metadata\": {\n"
      "    \"total_size\": 36\n"
      "  },\n"
      "  \"weight_map\": {\n"
      "    \"A\": \"model-00002-of-00002.safetensors\",\n"
      "    \"a.weight\": \"model-00001-of-00002.safetensors\",\n"
      "    \"b\": \"model-00001-of-00002.safetensors\",\n"
      "    \"c\": \"model-00002-of-00002.safetensors\"\n"
      "  }\n"
      "}\n";
  EXPECT_EQ(text, expected);
}

TEST(MakeIndexJson, LargeTotalSizeAndEmptyMap) {
  EXPECT_EQ(make_index_json(18446744073709551615ull, {}),
            "{\n  \"metadata\": {\n    \"total_size\": 18446744073709551615\n  },\n  \"weight_map\": {}\n}\n");
}

TEST(MakeIndexJson, WhatItWritesOpens) {
  TempDir dir;
  write_two_shards(dir);
  write_file(dir / "model.safetensors.index.json", make_index_json(36, {{"c", kShard2}, {"a", kShard1}, {"b", kShard1}}));
  const Checkpoint ckpt = Checkpoint::open(dir.path());
  EXPECT_EQ(ckpt.tensor_count(), 3u);
  EXPECT_EQ(ckpt.at("c").shard, 1u);
}

}  // namespace
}  // namespace pwmerge::test

// safetensors: writer/reader round trips, the exact bytes of the writer's header, and a
// catalogue of corrupt files that the reader must refuse with a one-line kFormat error.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/safetensors.h>
#include <pwmerge/formats/safetensors_writer.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <map>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

namespace pwmerge::test {
namespace {

std::vector<std::byte> zeros(std::size_t n) { return std::vector<std::byte>(n, std::byte{0}); }

std::vector<std::byte> bytes_from(const std::string& s) {
  std::vector<std::byte> out(s.size());
  if (!s.empty()) std::memcpy(out.data(), s.data(), s.size());
  return out;
}

std::string string_from(std::span<const std::byte> bytes) {
  return std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size());
}

// 8-byte little-endian length followed by arbitrary bytes (the length need not match).
std::vector<std::byte> raw_image(std::uint64_t header_length, const std::string& rest) {
  std::vector<std::byte> out;
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<std::byte>((header_length >> (8 * i)) & 0xFF));
  const auto tail = bytes_from(rest);
  out.insert(out.end(), tail.begin(), tail.end());
  return out;
}

// A deterministic, non-trivial byte pattern.
std::vector<std::byte> pattern_bytes(std::size_t n, unsigned seed) {
  std::vector<std::byte> out(n);
  for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<std::byte>((i * 37 + seed * 101 + 7) & 0xFF);
  return out;
}

std::uint64_t header_length_of(const std::vector<std::byte>& file) {
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | static_cast<std::uint8_t>(file[static_cast<std::size_t>(i)]);
  return n;
}

// ---------------------------------------------------------------------------------------------
// Round trips through SafetensorsWriter and SafetensorsFile::open.

struct DtypeCase {
  Dtype dtype;
  unsigned bits;
};
constexpr DtypeCase kEveryDtype[] = {
    {Dtype::kBOOL, 8},   {Dtype::kF4, 4},       {Dtype::kF6_E2M3, 6},     {Dtype::kF6_E3M2, 6},
    {Dtype::kU8, 8},     {Dtype::kI8, 8},       {Dtype::kF8_E5M2, 8},     {Dtype::kF8_E4M3, 8},
    {Dtype::kF8_E8M0, 8}, {Dtype::kF8_E4M3FNUZ, 8}, {Dtype::kF8_E5M2FNUZ, 8}, {Dtype::kI16, 16},
    {Dtype::kU16, 16},   {Dtype::kF16, 16},     {Dtype::kBF16, 16},       {Dtype::kI32, 32},
    {Dtype::kU32, 32},   {Dtype::kF32, 32},     {Dtype::kC64, 64},        {Dtype::kF64, 64},
    {Dtype::kI64, 64},   {Dtype::kU64, 64},
};

TEST(SafetensorsRoundTrip, EveryDtypeCopiesBytesExactly) {
  TempDir dir;
  // Shape [2, 4]: 8 elements fill whole bytes for every dtype, byte size = bits.
  std::vector<NamedTensor> tensors;
  unsigned seed = 0;
  for (const auto& c : kEveryDtype) {
    const std::string name = "t_" + std::string(dtype_name(c.dtype));
    tensors.push_back({name, c.dtype, {2, 4}, pattern_bytes(c.bits, seed++)});
  }
  write_safetensors(dir / "all.safetensors", tensors);
  const auto file = SafetensorsFile::open(dir / "all.safetensors");
  ASSERT_EQ(file.tensors().size(), tensors.size());
  EXPECT_EQ(file.path(), dir / "all.safetensors");
  for (const auto& t : tensors) {
    SCOPED_TRACE(t.name);
    const TensorInfo* info = file.find(t.name);
    ASSERT_NE(info, nullptr);
    EXPECT_EQ(info->dtype, t.dtype);
    EXPECT_EQ(info->shape, (Shape{2, 4}));
    EXPECT_EQ(info->numel(), 8u);
    EXPECT_EQ(info->byte_size(), t.bytes.size());
    const auto data = file.data(*info);
    ASSERT_EQ(data.size(), t.bytes.size());
    EXPECT_TRUE(std::equal(data.begin(), data.end(), t.bytes.begin()));
  }
  EXPECT_EQ(file.metadata(), (std::map<std::string, std::string>{{"format", "pt"}}));
  // The whole file: 8 + N + the sum of the sizes (8 bits per element-byte: sum of bits).
  std::uint64_t total = 0;
  for (const auto& c : kEveryDtype) total += c.bits;
  EXPECT_EQ(file.file_bytes().size(), file.data_start() + total);
}

TEST(SafetensorsRoundTrip, SubByteDtypesWithWholeBytes) {
  TempDir dir;
  const std::vector<NamedTensor> tensors{
      {"f4", Dtype::kF4, {3, 2}, pattern_bytes(3, 1)},        // 6 * 4 bits = 3 bytes
      {"f6a", Dtype::kF6_E2M3, {4}, pattern_bytes(3, 2)},     // 4 * 6 bits = 3 bytes
      {"f6b", Dtype::kF6_E3M2, {2, 2, 2}, pattern_bytes(6, 3)},  // 8 * 6 bits = 6 bytes
  };
  write_safetensors(dir / "sub.safetensors", tensors);
  const auto file = SafetensorsFile::open(dir / "sub.safetensors");
  for (const auto& t : tensors) {
    const auto data = file.data(file.at(t.name));
    EXPECT_EQ(string_from(data), string_from(t.bytes)) << t.name;
    EXPECT_EQ(file.at(t.name).shape, t.shape);
  }
}

TEST(SafetensorsRoundTrip, EmptyTensorsAndScalars) {
  TempDir dir;
  const std::vector<NamedTensor> tensors{
      f32_tensor("scalar", {}, {42.5f}),
      {"empty", Dtype::kF32, {0}, {}},
      {"empty2d", Dtype::kBF16, {3, 0}, {}},
      {"empty_i64", Dtype::kI64, {0, 5}, {}},
      f32_tensor("after", {2}, {-1.0f, 7.0f}),
  };
  write_safetensors(dir / "e.safetensors", tensors);
  const auto file = SafetensorsFile::open(dir / "e.safetensors");
  ASSERT_EQ(file.tensors().size(), 5u);
  const TensorInfo& scalar = file.at("scalar");
  EXPECT_TRUE(scalar.shape.empty());
  EXPECT_EQ(scalar.numel(), 1u);
  EXPECT_EQ(scalar.byte_size(), 4u);
  float v = 0;
  std::memcpy(&v, file.data(scalar).data(), 4);
  EXPECT_EQ(v, 42.5f);
  for (const char* name : {"empty", "empty2d", "empty_i64"}) {
    const TensorInfo& t = file.at(name);
    EXPECT_EQ(t.numel(), 0u) << name;
    EXPECT_EQ(t.begin, t.end) << name;
    EXPECT_TRUE(file.data(t).empty()) << name;
  }
  EXPECT_EQ(file.at("empty2d").shape, (Shape{3, 0}));
  EXPECT_EQ(read_matrix(file, "after")(1, 0), 7.0);
}

TEST(SafetensorsRoundTrip, NoTensorsAtAll) {
  TempDir dir;
  SafetensorsWriter writer(dir / "none.safetensors", {});
  writer.finish();
  const auto bytes = read_file(dir / "none.safetensors");
  // {"__metadata__":{"format":"pt"}} is 32 bytes: already a multiple of 8, no padding.
  EXPECT_EQ(string_from(bytes), string_from(raw_image(32, R"({"__metadata__":{"format":"pt"}})")));
  const auto file = SafetensorsFile::open(dir / "none.safetensors");
  EXPECT_TRUE(file.tensors().empty());
  EXPECT_EQ(file.data_start(), 40u);
}

TEST(SafetensorsRoundTrip, FromBytesCopiesTheImage) {
  auto image = safetensors_image(R"({"x":{"dtype":"U8","shape":[3],"data_offsets":[0,3]}})", bytes_from("abc"));
  const auto file = SafetensorsFile::from_bytes(image, "memory");
  std::fill(image.begin(), image.end(), std::byte{0});
  EXPECT_EQ(string_from(file.data(file.at("x"))), "abc");
  EXPECT_EQ(file.path(), "memory");
  // A copy keeps the bytes alive after the original is gone.
  std::optional<SafetensorsFile> copy;
  {
    const auto original = SafetensorsFile::from_bytes(
        safetensors_image(R"({"y":{"dtype":"U8","shape":[2],"data_offsets":[0,2]}})", bytes_from("hi")), "m2");
    copy.emplace(original);
  }
  EXPECT_EQ(string_from(copy->data(copy->at("y"))), "hi");
}

TEST(SafetensorsRoundTrip, MappedDataOutlivesTheOpenCall) {
  TempDir dir;
  write_safetensors(dir / "a.safetensors", {f32_tensor("w", {2, 2}, {1, 2, 3, 4})});
  std::optional<SafetensorsFile> copy;
  {
    const auto file = SafetensorsFile::open(dir / "a.safetensors");
    copy.emplace(file);
  }
  std::filesystem::remove(dir / "a.safetensors");  // the mapping stays valid after unlink
  EXPECT_EQ(read_matrix(*copy, "w")(1, 1), 4.0);
}

// ---------------------------------------------------------------------------------------------
// The writer's exact layout.

TEST(SafetensorsWriterLayout, CompactHeaderBytesForASmallFile) {
  TempDir dir;
  write_safetensors(dir / "x.safetensors", {f32_tensor("x", {2}, {1.0f, 2.0f})});
  // 85 bytes of compact JSON + 3 spaces = 88; data 1.0f, 2.0f little-endian.
  const std::string header = R"({"__metadata__":{"format":"pt"},"x":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
  ASSERT_EQ(header.size(), 85u);
  const std::string expected =
      string_from(raw_image(88, header + "   ")) + std::string("\x00\x00\x80\x3F\x00\x00\x00\x40", 8);
  EXPECT_EQ(string_from(read_file(dir / "x.safetensors")), expected);
}

TEST(SafetensorsWriterLayout, CompactHeaderBytesWithTwoDtypes) {
  TempDir dir;
  // Reference order puts the 64-bit tensor first even though its name sorts later.
  const std::vector<NamedTensor> tensors{
      {"a", Dtype::kBF16, {1, 2}, bytes_from(std::string("\x80\x3F\x00\xC0", 4))},
      {"b", Dtype::kI64, {}, bytes_from(std::string("\x05\x00\x00\x00\x00\x00\x00\x00", 8))},
  };
  write_safetensors(dir / "two.safetensors", tensors);
  const std::string header =
      R"({"__metadata__":{"format":"pt"},"b":{"dtype":"I64","shape":[],"data_offsets":[0,8]},)"
      R"("a":{"dtype":"BF16","shape":[1,2],"data_offsets":[8,12]}})";
  ASSERT_EQ(header.size(), 141u);
  const std::string expected = string_from(raw_image(144, header + "   ")) +
                               std::string("\x05\x00\x00\x00\x00\x00\x00\x00", 8) + std::string("\x80\x3F\x00\xC0", 4);
  EXPECT_EQ(string_from(read_file(dir / "two.safetensors")), expected);
}

TEST(SafetensorsWriterLayout, HeaderIsPaddedWithSpacesToAMultipleOf8) {
  TempDir dir;
  // Names of 1..16 characters move the JSON length through every residue mod 8.
  for (std::size_t len = 1; len <= 16; ++len) {
    const std::string name(len, 'n');
    const std::string path = dir / (std::to_string(len) + "-padded.safetensors");
    write_safetensors(path, {f32_tensor(name, {1}, {3.0f})});
    const auto bytes = read_file(path);
    const std::uint64_t n = header_length_of(bytes);
    EXPECT_EQ(n % 8, 0u) << len;
    const std::string header = string_from(std::span<const std::byte>(bytes).subspan(8, n));
    const auto last_brace = header.find_last_of('}');
    ASSERT_NE(last_brace, std::string::npos);
    const std::string padding = header.substr(last_brace + 1);
    EXPECT_LT(padding.size(), 8u) << len;
    EXPECT_EQ(padding, std::string(padding.size(), ' ')) << len;
    // Compact JSON: no whitespace inside, and __metadata__ {"format":"pt"} comes first.
    EXPECT_EQ(header.substr(0, last_brace + 1).find(' '), std::string::npos) << len;
    EXPECT_EQ(header.rfind(R"({"__metadata__":{"format":"pt"},)", 0), 0u) << len;
    EXPECT_EQ(bytes.size(), 8 + n + 4);
  }
}

TEST(SafetensorsWriterLayout, MetadataChoices) {
  TempDir dir;
  {
    SafetensorsWriter w(dir / "none.safetensors", {{"x", Dtype::kU8, {1}}}, {});
    w.write_tensor("x", bytes_from("z"));
    w.finish();
    const auto bytes = read_file(dir / "none.safetensors");
    const std::string header = R"({"x":{"dtype":"U8","shape":[1],"data_offsets":[0,1]}})";  // 53 bytes
    EXPECT_EQ(string_from(bytes), string_from(raw_image(56, header + "   ")) + "z");
    EXPECT_TRUE(SafetensorsFile::open(dir / "none.safetensors").metadata().empty());
  }
  {
    SafetensorsWriter w(dir / "meta.safetensors", {}, {{"zeta", "last"}, {"format", "pt"}, {"alpha", "\"q\""}});
    w.finish();
    const auto file = SafetensorsFile::open(dir / "meta.safetensors");
    EXPECT_EQ(file.metadata(),
              (std::map<std::string, std::string>{{"alpha", "\"q\""}, {"format", "pt"}, {"zeta", "last"}}));
    const auto bytes = read_file(dir / "meta.safetensors");
    const std::string header = string_from(std::span<const std::byte>(bytes).subspan(8));
    EXPECT_EQ(header.rfind(R"({"__metadata__":{"alpha":"\"q\"","format":"pt","zeta":"last"}})", 0), 0u) << header;
  }
}

TEST(SafetensorsWriterLayout, ReferenceOrderIsDtypeDescendingThenName) {
  // The reference writer sorts by its Dtype enum, largest first (U64, I64, F64, C64, F32, U32,
  // I32, BF16, F16, U16, I16, F8..., I8, U8, F6..., F4, BOOL), then by name.
  const std::vector<TensorPlan> plans{
      {"h", Dtype::kBOOL, {1}}, {"a", Dtype::kF64, {1}},  {"z", Dtype::kF32, {1}}, {"b", Dtype::kI64, {1}},
      {"c", Dtype::kU64, {1}},  {"d", Dtype::kC64, {1}},  {"f", Dtype::kBF16, {1}}, {"g", Dtype::kF16, {1}},
      {"i", Dtype::kU8, {1}},   {"j", Dtype::kF4, {2}},   {"k", Dtype::kI8, {1}},  {"e", Dtype::kF32, {1}},
      {"m", Dtype::kI16, {1}},  {"n", Dtype::kU16, {1}},  {"o", Dtype::kI32, {1}}, {"p", Dtype::kU32, {1}},
      {"q", Dtype::kF8_E4M3, {1}}, {"r", Dtype::kF8_E5M2, {1}}, {"s", Dtype::kF6_E2M3, {4}}, {"t", Dtype::kF6_E3M2, {4}},
  };
  std::vector<std::string> names;
  for (const auto& p : reference_order(plans)) names.push_back(p.name);
  const std::vector<std::string> expected{"c", "b", "a", "d", "e", "z", "p", "o", "f", "g", "n", "m",
                                          "q", "r", "k", "i", "t", "s", "j", "h"};
  EXPECT_EQ(names, expected);
  // Within one dtype: by name, byte-wise.
  std::vector<std::string> same;
  for (const auto& p : reference_order({{"b.2", Dtype::kF32, {1}}, {"B", Dtype::kF32, {1}}, {"b.10", Dtype::kF32, {1}},
                                        {"a", Dtype::kF32, {1}}}))
    same.push_back(p.name);
  EXPECT_EQ(same, (std::vector<std::string>{"B", "a", "b.10", "b.2"}));
}

TEST(SafetensorsWriterLayout, WrittenFileFollowsTheGivenOrderAndOffsetsAreContiguous) {
  TempDir dir;
  write_safetensors(dir / "o.safetensors",
                    {f32_tensor("w2", {1}, {2}), {"i", Dtype::kI64, {2}, zeros(16)}, f32_tensor("w1", {3}, {1, 1, 1}),
                     {"h", Dtype::kF16, {1}, zeros(2)}});
  const auto file = SafetensorsFile::open(dir / "o.safetensors");
  std::vector<std::string> order;
  for (const auto& t : file.tensors()) order.push_back(t.name);
  EXPECT_EQ(order, (std::vector<std::string>{"i", "w1", "w2", "h"}));
  EXPECT_EQ(file.at("i").begin, 0u);
  EXPECT_EQ(file.at("w1").begin, 16u);
  EXPECT_EQ(file.at("w2").begin, 28u);
  EXPECT_EQ(file.at("h").begin, 32u);
  EXPECT_EQ(file.at("h").end, 34u);
  EXPECT_EQ(file.data_start() % 8, 0u);
  EXPECT_EQ(data_bytes({{"a", Dtype::kF32, {3, 5}}, {"b", Dtype::kF4, {6}}, {"c", Dtype::kU64, {}}}), 60u + 3 + 8);
}

TEST(SafetensorsWriterErrors, RefusesRepeatedOrReservedNamesAndLeavesNoFile) {
  TempDir dir;
  try {
    SafetensorsWriter w(dir / "dup.safetensors", {{"x", Dtype::kF32, {1}}, {"x", Dtype::kF16, {1}}});
    FAIL() << "repeated name accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kUsage);
    EXPECT_NE(std::string(e.what()).find("tensor 'x'"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(std::filesystem::exists(dir / "dup.safetensors"));
  EXPECT_THROW(SafetensorsWriter(dir / "meta.safetensors", {{"__metadata__", Dtype::kF32, {1}}}), Error);
  EXPECT_FALSE(std::filesystem::exists(dir / "meta.safetensors"));
}

TEST(SafetensorsWriterErrors, FinishBeforeEveryTensorIsWritten) {
  TempDir dir;
  {
    SafetensorsWriter w(dir / "short.safetensors", {{"x", Dtype::kF32, {1}}, {"y", Dtype::kF32, {1}}});
    w.write_tensor("x", zeros(4));
    try {
      w.finish();
      FAIL() << "finish() accepted a missing tensor";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("only 1 of 2 tensors"), std::string::npos) << e.what();
    }
  }
  EXPECT_FALSE(std::filesystem::exists(dir / "short.safetensors"));
}

TEST(SafetensorsWriterErrors, SubByteTensorThatDoesNotFillBytes) {
  const TensorPlan plan{"odd", Dtype::kF4, {3}};
  try {
    (void)plan.byte_size();
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kShape);
    EXPECT_NE(std::string(e.what()).find("odd"), std::string::npos);
  }
}

// ---------------------------------------------------------------------------------------------
// Reader details that must be accepted.

TEST(SafetensorsReader, LeadingWhitespaceBeforeTheJsonIsAccepted) {
  const std::string header = " \n\t\r " R"({"x":{"dtype":"U8","shape":[2],"data_offsets":[0,2]}})";
  const auto file = SafetensorsFile::from_bytes(safetensors_image(header, bytes_from("ok")), "lead");
  EXPECT_EQ(string_from(file.data(file.at("x"))), "ok");
  EXPECT_EQ(file.data_start(), 8u + header.size());
}

TEST(SafetensorsReader, TrailingWhitespacePaddingIsAccepted) {
  for (const std::string pad : {"\t", "\n", "\r\n", " \t\n\r   "}) {
    const auto file = SafetensorsFile::from_bytes(
        safetensors_image(R"({"x":{"dtype":"U8","shape":[1],"data_offsets":[0,1]}})" + pad, bytes_from("!")), "trail");
    EXPECT_EQ(string_from(file.data(file.at("x"))), "!");
  }
}

TEST(SafetensorsReader, UnknownFieldsInATensorEntryAreIgnored) {
  const auto file = SafetensorsFile::from_bytes(
      safetensors_image(R"({"x":{"layout":"strided","dtype":"I16","shape":[1],"extra":{"a":[1,2.5,null]},)"
                        R"("data_offsets":[0,2],"quant":null}})",
                        bytes_from("\x01\x02")),
      "extra");
  EXPECT_EQ(file.at("x").dtype, Dtype::kI16);
  EXPECT_EQ(file.at("x").shape, (Shape{1}));
}

TEST(SafetensorsReader, TensorsAreSortedByOffsetWhateverTheHeaderOrder) {
  const auto file = SafetensorsFile::from_bytes(
      safetensors_image(R"({"late":{"dtype":"U8","shape":[2],"data_offsets":[3,5]},)"
                        R"("__metadata__":{"format":"pt","note":"é ☃"},)"
                        R"("zero":{"dtype":"U8","shape":[0],"data_offsets":[0,0]},)"
                        R"("early":{"dtype":"U8","shape":[3],"data_offsets":[0,3]},)"
                        R"("tail":{"dtype":"BOOL","shape":[0],"data_offsets":[5,5]}})",
                        bytes_from("abcde")),
      "order");
  std::vector<std::string> names;
  for (const auto& t : file.tensors()) names.push_back(t.name);
  EXPECT_EQ(names, (std::vector<std::string>{"zero", "early", "late", "tail"}));
  EXPECT_EQ(string_from(file.data(file.at("late"))), "de");
  EXPECT_EQ(file.metadata().at("note"), "é ☃");
}

TEST(SafetensorsReader, EmptyHeaderAndNoData) {
  const auto file = SafetensorsFile::from_bytes(safetensors_image("{}", {}), "empty-header");
  EXPECT_TRUE(file.tensors().empty());
  EXPECT_TRUE(file.metadata().empty());
  EXPECT_EQ(file.data_start(), 10u);
}

TEST(SafetensorsReader, LargeIntegersStayExact) {
  // Offsets and dimensions above 2^53 are parsed as integers: a 2^53 + 1 element U8 tensor whose
  // offsets say exactly that fails only on the data buffer size, and the message keeps the digits.
  try {
    (void)SafetensorsFile::from_bytes(
        safetensors_image(R"({"big":{"dtype":"U8","shape":[9007199254740993],"data_offsets":[0,9007199254740993]}})", {}),
        "big.safetensors");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("9007199254740993"), std::string::npos) << e.what();
  }
}

TEST(SafetensorsReader, FindAndAt) {
  const auto file = SafetensorsFile::from_bytes(
      safetensors_image(R"({"x":{"dtype":"U8","shape":[1],"data_offsets":[0,1]}})", bytes_from("q")), "lookup.safetensors");
  EXPECT_NE(file.find("x"), nullptr);
  EXPECT_EQ(file.find("y"), nullptr);
  EXPECT_EQ(file.find("x "), nullptr);
  try {
    (void)file.at("missing.weight");
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kFormat);
    const std::string what = e.what();
    EXPECT_NE(what.find("lookup.safetensors"), std::string::npos) << what;
    EXPECT_NE(what.find("missing.weight"), std::string::npos) << what;
  }
}

TEST(SafetensorsReader, OpenMissingFileOrFolderIsAnIoError) {
  TempDir dir;
  try {
    (void)SafetensorsFile::open(dir / "nope.safetensors");
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kIo);
    EXPECT_NE(std::string(e.what()).find(dir / "nope.safetensors"), std::string::npos);
  }
  try {
    (void)SafetensorsFile::open(dir.path());
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kIo);
  }
}

TEST(SafetensorsReader, CheckedNumel) {
  EXPECT_EQ(checked_numel({}, "s"), 1u);
  EXPECT_EQ(checked_numel({3, 5, 7}, "s"), 105u);
  EXPECT_EQ(checked_numel({4294967296ull, 4294967295ull}, "s"), 18446744069414584320ull);
  // A zero before the large dimensions keeps the product at 0, as in the reference reader.
  EXPECT_EQ(checked_numel({0, 9223372036854775808ull, 4}, "s"), 0u);
  EXPECT_THROW((void)checked_numel({9223372036854775808ull, 4, 0}, "s"), Error);
  EXPECT_THROW((void)checked_numel({4294967296ull, 4294967296ull}, "s"), Error);
  EXPECT_EQ(shape_to_string({}), "[]");
  EXPECT_EQ(shape_to_string({2, 30, 400}), "[2, 30, 400]");
}

// ---------------------------------------------------------------------------------------------
// The catalogue of corrupt files.

struct CorruptCase {
  std::string name;               // test name
  std::vector<std::byte> image;   // the whole file
  std::string expect;             // substring of the message
  std::string tensor;             // tensor the message must name, or empty
};

std::string entry(const std::string& name, const std::string& dtype, const std::string& shape, const std::string& offsets) {
  return "\"" + name + "\":{\"dtype\":\"" + dtype + "\",\"shape\":" + shape + ",\"data_offsets\":" + offsets + "}";
}

std::vector<CorruptCase> corrupt_cases() {
  const std::string deep = std::string(70, '[') + std::string(70, ']');
  return {
      {"EmptyFile", {}, "file is 0 bytes", ""},
      {"SevenBytes", zeros(7), "file is 7 bytes", ""},
      {"HeaderLongerThanTheLimit", raw_image(100'000'001, "{}"), "header length 100000001 exceeds the limit of 100000000", ""},
      {"HeaderLengthAllOnes", raw_image(~0ull, "{}"), "header length 18446744073709551615 exceeds", ""},
      {"HeaderLengthPastEof", raw_image(64, "{}        "), "header length 64 runs past the end of the 18-byte file", ""},
      {"HeaderLengthZero", raw_image(0, ""), "invalid JSON", ""},
      {"HeaderNotUtf8", safetensors_image("{\"a\xff\":{}}", {}), "not valid UTF-8", ""},
      {"HeaderOverlongUtf8", safetensors_image("{\"\xc0\xaf\":{}}", {}), "not valid UTF-8", ""},
      {"BadJson", safetensors_image(R"({"t":{"dtype":"F32",)", {}), "invalid JSON", ""},
      {"PaddedWithNulBytes", safetensors_image(std::string("{}\0\0\0\0\0\0", 8), {}), "invalid JSON", ""},
      {"GarbageAfterANulByte",
       safetensors_image(std::string("{}\0", 3) + "{" + entry("hidden", "U8", "[1]", "[0,1]") + "}", zeros(1)),
       "NUL byte at offset 2", ""},
      {"JsonComment", safetensors_image("{} // x", {}), "invalid JSON", ""},
      {"HeaderIsAnArray", safetensors_image(R"([{"dtype":"F32","shape":[],"data_offsets":[0,4]}])", zeros(4)),
       "header must be a JSON object", ""},
      {"HeaderIsAString", safetensors_image(R"("{}")", {}), "header must be a JSON object", ""},
      {"NestsTooDeep", safetensors_image("{\"t\":{\"x\":" + deep + "}}", {}), "nests deeper than 64", ""},
      {"EntryNotAnObject", safetensors_image(R"({"t":[1,2]})", {}), "header entry must be an object", "t"},
      {"MissingDtype", safetensors_image(R"({"t":{"shape":[1],"data_offsets":[0,4]}})", zeros(4)), "'dtype'", "t"},
      {"DtypeNotAString", safetensors_image(R"({"t":{"dtype":32,"shape":[1],"data_offsets":[0,4]}})", zeros(4)), "'dtype'", "t"},
      {"UnknownDtype", safetensors_image("{" + entry("t", "F33", "[1]", "[0,4]") + "}", zeros(4)), "unknown dtype 'F33'", "t"},
      {"LowerCaseDtype", safetensors_image("{" + entry("t", "f32", "[1]", "[0,4]") + "}", zeros(4)), "unknown dtype 'f32'", "t"},
      {"MissingShape", safetensors_image(R"({"t":{"dtype":"F32","data_offsets":[0,4]}})", zeros(4)), "'shape'", "t"},
      {"ShapeNotAnArray", safetensors_image("{" + entry("t", "F32", "1", "[0,4]") + "}", zeros(4)), "'shape'", "t"},
      {"ShapeWithAFloat", safetensors_image("{" + entry("t", "F32", "[2.0]", "[0,8]") + "}", zeros(8)),
       "shape entries must be non-negative integers, got 2.0", "t"},
      {"ShapeWithAnExponent", safetensors_image("{" + entry("t", "F32", "[2e0]", "[0,8]") + "}", zeros(8)),
       "shape entries must be non-negative integers", "t"},
      {"NegativeShape", safetensors_image("{" + entry("t", "F32", "[2,-1]", "[0,0]") + "}", {}),
       "shape entries must be non-negative integers, got -1", "t"},
      {"ShapeWithAString", safetensors_image("{" + entry("t", "F32", "[\"2\"]", "[0,8]") + "}", zeros(8)),
       "shape entries must be non-negative integers", "t"},
      {"RankAboveTheLimit", safetensors_image("{" + entry("t", "F32", "[1,1,1,1,1,1,1,1,1]", "[0,4]") + "}", zeros(4)),
       "rank 9 exceeds the limit of 8", "t"},
      {"MissingOffsets", safetensors_image(R"({"t":{"dtype":"F32","shape":[1]}})", zeros(4)), "data_offsets", "t"},
      {"ThreeOffsets", safetensors_image("{" + entry("t", "F32", "[1]", "[0,4,4]") + "}", zeros(4)), "data_offsets", "t"},
      {"OffsetsAsFloats", safetensors_image("{" + entry("t", "F32", "[1]", "[0.0,4.0]") + "}", zeros(4)),
       "data_offsets must be non-negative integers, got 0.0", "t"},
      {"NegativeOffset", safetensors_image("{" + entry("t", "F32", "[1]", "[-4,0]") + "}", zeros(4)),
       "data_offsets must be non-negative integers, got -4", "t"},
      {"EndBeforeBegin", safetensors_image("{" + entry("t", "F32", "[1]", "[4,0]") + "}", zeros(4)),
       "data_offsets [4, 0] end before they begin", "t"},
      {"OverlappingOffsets",
       safetensors_image("{" + entry("a", "F32", "[2]", "[0,8]") + "," + entry("b", "F32", "[2]", "[4,12]") + "}", zeros(12)),
       "begin at 4, overlapping the previous tensor which ends at 8", "b"},
      {"GapBetweenTensors",
       safetensors_image("{" + entry("a", "F32", "[1]", "[0,4]") + "," + entry("b", "F32", "[1]", "[8,12]") + "}", zeros(12)),
       "begin at 8, leaving a gap after byte 4", "b"},
      {"FirstTensorNotAtZero", safetensors_image("{" + entry("a", "F32", "[1]", "[4,8]") + "}", zeros(8)),
       "begin at 4, leaving a gap after byte 0", "a"},
      {"TrailingBytes", safetensors_image("{" + entry("a", "F32", "[1]", "[0,4]") + "}", zeros(5)),
       "tensors cover 4 bytes but the data buffer holds 5", ""},
      {"TrailingBytesWithoutTensors", safetensors_image("{}", zeros(1)), "tensors cover 0 bytes but the data buffer holds 1", ""},
      {"DataShorterThanTheHeader", safetensors_image("{" + entry("a", "F32", "[2]", "[0,8]") + "}", zeros(4)),
       "tensors cover 8 bytes but the data buffer holds 4", ""},
      {"SpanDoesNotMatchShape", safetensors_image("{" + entry("t", "F32", "[3]", "[0,8]") + "}", zeros(8)),
       "data_offsets span 8 bytes but F32 [3] needs 12", "t"},
      {"SpanDoesNotMatchScalar", safetensors_image("{" + entry("s", "F64", "[]", "[0,4]") + "}", zeros(4)),
       "data_offsets span 4 bytes but F64 [] needs 8", "s"},
      {"NonEmptySpanForAnEmptyTensor", safetensors_image("{" + entry("e", "I32", "[4,0]", "[0,4]") + "}", zeros(4)),
       "data_offsets span 4 bytes but I32 [4, 0] needs 0", "e"},
      {"DuplicateTensorName",
       safetensors_image("{" + entry("t", "F32", "[1]", "[0,4]") + "," + entry("t", "F32", "[1]", "[4,8]") + "}", zeros(8)),
       "repeats the key 't'", ""},
      {"DuplicateKeyInsideAnEntry", safetensors_image(R"({"t":{"dtype":"F32","dtype":"F16","shape":[1],"data_offsets":[0,4]}})", zeros(4)),
       "repeats the key 'dtype'", ""},
      {"MetadataWithANumber", safetensors_image(R"({"__metadata__":{"format":"pt","step":1}})", {}),
       "__metadata__ value for 'step' must be a string, got 1", ""},
      {"MetadataWithAnObject", safetensors_image(R"({"__metadata__":{"cfg":{"a":"b"}}})", {}),
       "__metadata__ value for 'cfg' must be a string", ""},
      {"MetadataNotAnObject", safetensors_image(R"({"__metadata__":"pt"})", {}), "__metadata__ must be an object", ""},
      {"ElementCountOverflows",
       safetensors_image("{" + entry("huge", "U8", "[4294967296,4294967297]", "[0,0]") + "}", {}),
       "element count of shape [4294967296, 4294967297] overflows 64 bits", "huge"},
      {"ByteSizeOverflows", safetensors_image("{" + entry("huge", "U64", "[2305843009213693952]", "[0,0]") + "}", {}),
       "byte size of shape [2305843009213693952] overflows 64 bits", "huge"},
      {"F4WithAnOddElementCount", safetensors_image("{" + entry("q", "F4", "[3]", "[0,2]") + "}", zeros(2)),
       "3 elements of F4 do not fill whole bytes", "q"},
      {"F6WithOneElement", safetensors_image("{" + entry("q", "F6_E2M3", "[1]", "[0,1]") + "}", zeros(1)),
       "1 elements of F6_E2M3 do not fill whole bytes", "q"},
      {"OffsetAbove2Pow53",
       safetensors_image("{" + entry("t", "U8", "[1]", "[0,9007199254740993]") + "}", zeros(1)),
       "data_offsets span 9007199254740993 bytes but U8 [1] needs 1", "t"},
      {"BeginAbove2Pow53",
       safetensors_image("{" + entry("t", "U8", "[0]", "[9007199254740993,9007199254740993]") + "}", {}),
       "begin at 9007199254740993, leaving a gap after byte 0", "t"},
      {"OffsetAbove2Pow64", safetensors_image("{" + entry("t", "U8", "[1]", "[0,18446744073709551616]") + "}", zeros(1)),
       "data_offsets must be non-negative integers", "t"},
  };
}

// gtest prints a failing parameter with this instead of a byte dump.
void PrintTo(const CorruptCase& c, std::ostream* os) { *os << c.name; }

class SafetensorsCorrupt : public ::testing::TestWithParam<CorruptCase> {};

void expect_rejected(const CorruptCase& c, const std::string& source, bool from_file) {
  try {
    if (from_file) (void)SafetensorsFile::open(source);
    else (void)SafetensorsFile::from_bytes(c.image, source);
    ADD_FAILURE() << c.name << ": accepted";
  } catch (const Error& e) {
    const std::string what = e.what();
    EXPECT_EQ(e.category(), ErrorCategory::kFormat) << what;
    EXPECT_NE(what.find(source), std::string::npos) << "does not name the file: " << what;
    EXPECT_NE(what.find(c.expect), std::string::npos) << "expected \"" << c.expect << "\" in: " << what;
    if (!c.tensor.empty()) {
      EXPECT_NE(what.find("tensor '" + c.tensor + "'"), std::string::npos) << "does not name the tensor: " << what;
    }
    EXPECT_EQ(what.find('\n'), std::string::npos) << "not one line: " << what;
  }
}

TEST_P(SafetensorsCorrupt, IsRejectedInMemoryAndOnDisk) {
  const CorruptCase& c = GetParam();
  expect_rejected(c, "corrupt-" + c.name + ".safetensors", false);
  TempDir dir;
  const std::string path = dir / (c.name + ".safetensors");
  write_file(path, c.image);
  expect_rejected(c, path, true);
  // parse_safetensors itself, the function the fuzzer drives.
  EXPECT_THROW((void)parse_safetensors(c.image, "p"), Error);
}

// Numbered instances: CTest's gtest_discover_tests then names each one after PrintTo, e.g.
// Catalogue/SafetensorsCorrupt.IsRejectedInMemoryAndOnDisk/EmptyFile.
INSTANTIATE_TEST_SUITE_P(Catalogue, SafetensorsCorrupt, ::testing::ValuesIn(corrupt_cases()));

}  // namespace
}  // namespace pwmerge::test

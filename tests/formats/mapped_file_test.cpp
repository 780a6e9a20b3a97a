// MappedFile, read_small_file and SHA-256 digests.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/mapped_file.h>
#include <pwmerge/formats/sha256.h>

#include <gtest/gtest.h>

#include <string>

namespace pwmerge::test {
namespace {

std::span<const std::byte> as_bytes(std::string_view s) {
  return {reinterpret_cast<const std::byte*>(s.data()), s.size()};
}

TEST(MappedFile, MapsTheWholeFile) {
  TempDir dir;
  write_file(dir / "f", std::string("hello\0world", 11));
  const auto m = MappedFile::open(dir / "f");
  EXPECT_EQ(m->size(), 11u);
  EXPECT_EQ(m->path(), dir / "f");
  EXPECT_EQ(std::string(reinterpret_cast<const char*>(m->bytes().data()), m->size()), std::string("hello\0world", 11));
  // pread-based copies of a range, and releasing pages keeps views readable.
  std::byte out[5];
  m->read_into(6, out);
  EXPECT_EQ(std::string(reinterpret_cast<const char*>(out), 5), "world");
  m->release(0, 11);
  EXPECT_EQ(static_cast<char>(m->bytes()[6]), 'w');
}

TEST(MappedFile, EmptyFileIsAnEmptySpan) {
  TempDir dir;
  write_file(dir / "empty", std::string());
  const auto m = MappedFile::open(dir / "empty");
  EXPECT_EQ(m->size(), 0u);
  EXPECT_TRUE(m->bytes().empty());
  m->release(0, 10);  // nothing mapped: a no-op
}

TEST(MappedFile, Errors) {
  TempDir dir;
  try {
    (void)MappedFile::open(dir / "missing");
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kIo);
    EXPECT_NE(std::string(e.what()).find(dir / "missing"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("No such file"), std::string::npos) << e.what();
  }
  EXPECT_THROW((void)MappedFile::open(dir.path()), Error);  // a folder
}

TEST(ReadSmallFile, ReadsAndCaps) {
  TempDir dir;
  write_file(dir / "f", std::string(100, 'x'));
  EXPECT_EQ(read_small_file(dir / "f", 100), std::string(100, 'x'));
  try {
    (void)read_small_file(dir / "f", 99);
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kFormat);
    EXPECT_NE(std::string(e.what()).find("file is 100 bytes, more than the limit of 99"), std::string::npos) << e.what();
  }
  EXPECT_THROW((void)read_small_file(dir / "missing", 10), Error);
  EXPECT_THROW((void)read_small_file(dir.path(), 10), Error);
}

TEST(Sha256, KnownVectors) {
  // FIPS 180-2 test vectors.
  EXPECT_EQ(sha256_hex({}), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  EXPECT_EQ(sha256_hex(as_bytes("abc")), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  EXPECT_EQ(sha256_hex(as_bytes("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq")),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
}

TEST(Sha256, IncrementalAndFile) {
  Sha256 h;
  h.update(std::string_view("a"));
  h.update(as_bytes("b"));
  h.update(std::string_view(""));
  h.update(std::string_view("c"));
  EXPECT_EQ(h.hex_digest(), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  TempDir dir;
  write_file(dir / "abc", std::string("abc"));
  EXPECT_EQ(sha256_file(dir / "abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  write_file(dir / "million", std::string(1000000, 'a'));
  EXPECT_EQ(sha256_file(dir / "million"), "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
  write_file(dir / "empty", std::string());
  EXPECT_EQ(sha256_file(dir / "empty"), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
}

}  // namespace
}  // namespace pwmerge::test

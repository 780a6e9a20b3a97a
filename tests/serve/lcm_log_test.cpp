// LCM event logs are checked before liblcm replays them (it trusts the lengths: a crafted one
// crashed it, a corrupt header ended the replay with exit 0). The logs here are written by
// liblcm itself (lcm::LogFile), then damaged byte by byte.
#include "serve/serve_fixture.h"
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/lcm_log.h>

#include <lcm/lcm-cpp.hpp>

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

// Three events of 10, 20 and 30 bytes on channel "C"; returns the offset of each header.
std::vector<std::uint64_t> write_log(const std::string& path) {
  lcm::LogFile log(path, "w");
  EXPECT_TRUE(log.good());
  std::vector<std::uint64_t> offsets;
  std::uint64_t at = 0;
  for (int i = 1; i <= 3; ++i) {
    std::vector<std::uint8_t> bytes(static_cast<std::size_t>(10 * i), static_cast<std::uint8_t>(i));
    lcm::LogEvent event;
    event.eventnum = i;
    event.timestamp = 1000 * i;
    event.channel = "C";
    event.datalen = static_cast<std::int32_t>(bytes.size());
    event.data = bytes.data();
    EXPECT_EQ(log.writeEvent(&event), 0);
    offsets.push_back(at);
    at += 28 + 1 + bytes.size();
  }
  return offsets;
}

void poke_be32(const std::string& path, std::uint64_t offset, std::uint32_t value) {
  std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
  f.seekp(static_cast<std::streamoff>(offset));
  const char bytes[4] = {static_cast<char>(value >> 24), static_cast<char>(value >> 16), static_cast<char>(value >> 8), static_cast<char>(value)};
  f.write(bytes, 4);
}

Caught check(const std::string& path) {
  return catch_error([&] { check_lcm_log(path); });
}

TEST(LcmLog, AcceptsWhatLiblcmWritesAndCountsEvents) {
  TempDir dir;
  const std::string path = dir / "ok.lcmlog";
  write_log(path);
  EXPECT_EQ(fs::file_size(path), 3u * 29 + 60);  // the header layout above is liblcm's
  EXPECT_EQ(check_lcm_log(path), 3u);
}

TEST(LcmLog, EveryDamagedHeaderIsRefusedNamingItsOffset) {
  TempDir dir;
  const std::string path = dir / "bad.lcmlog";
  struct Damage {
    const char* what;
    std::uint64_t field;  // offset within the second event's header
    std::uint32_t value;
    const char* expected;
  };
  for (const Damage& d : {Damage{"sync", 0, 0x12345678u, "no sync word"}, Damage{"huge data", 24, 0x7fffffffu, "data length 2147483647"},
                          Damage{"data past the end", 24, 1000u, "runs past the end"}, Damage{"no channel", 20, 0u, "channel length 0"},
                          Damage{"long channel", 20, 100000u, "channel length 100000"}}) {
    SCOPED_TRACE(d.what);
    const auto offsets = write_log(path);
    poke_be32(path, offsets[1] + d.field, d.value);
    const Caught c = check(path);
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kFormat);
    EXPECT_NE(c.what.find(d.expected), std::string::npos) << c.what;
    EXPECT_NE(c.what.find("at byte " + std::to_string(offsets[1])), std::string::npos) << c.what;
    EXPECT_NE(c.what.find("event 1"), std::string::npos) << c.what;
  }
  write_log(path);
  fs::resize_file(path, fs::file_size(path) - 5);
  const Caught cut = check(path);
  ASSERT_TRUE(cut.thrown);
  EXPECT_NE(cut.what.find("runs past the end"), std::string::npos) << cut.what;
}

TEST(LcmLog, ServeRefusesACorruptLogBeforeReplayingIt) {
  const TinyRoutingBank tiny;
  TempDir dir;
  const std::string in = dir / "in.lcmlog";
  const auto offsets = write_log(in);
  poke_be32(in, offsets[2] + 24, 0x7fffffffu);  // liblcm 1.3.1 segfaulted on this
  std::string err;
  EXPECT_EQ(run_cli("serve --expert " + tiny.folders[0] + " --expert " + tiny.folders[1] + " '--lcm-url=file://" + in +
                        "?mode=r&speed=0' '--decision-url=file://" + (dir / "out.lcmlog") + "?mode=w'",
                    nullptr, &err),
            1)
      << err;
  EXPECT_NE(err.find(in), std::string::npos) << err;
  EXPECT_NE(err.find("at byte " + std::to_string(offsets[2])), std::string::npos) << err;
}

}  // namespace
}  // namespace pwmerge::test

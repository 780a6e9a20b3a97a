#include <pwmerge/lcm_log.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/mapped_file.h>

#include <array>

namespace pwmerge {
namespace {

std::uint64_t big_endian(const std::byte* p, int bytes) {
  std::uint64_t v = 0;
  for (int i = 0; i < bytes; ++i) v = (v << 8) | static_cast<std::uint8_t>(p[i]);
  return v;
}

}  // namespace

std::uint64_t check_lcm_log(const std::string& path) {
  const auto file = MappedFile::open(path);  // read with pread below, never through the mapping
  const std::uint64_t size = file->size();
  constexpr std::uint64_t kHeader = 4 + 8 + 8 + 4 + 4;
  std::array<std::byte, kHeader> header{};
  std::uint64_t at = 0, events = 0;
  while (at < size) {
    auto bad = [&](const std::string& what) {
      throw Error(ErrorCategory::kFormat, path, "", at, "event " + std::to_string(events) + " of the LCM log: " + what);
    };
    if (size - at < kHeader) bad("the header is cut short (" + std::to_string(size - at) + " bytes left)");
    file->read_into(static_cast<std::size_t>(at), header);
    const auto sync = static_cast<std::uint32_t>(big_endian(header.data(), 4));
    const std::uint64_t channel = big_endian(header.data() + 20, 4), data = big_endian(header.data() + 24, 4);
    if (sync != kLcmLogSyncWord) bad("no sync word (a corrupt or foreign file)");
    if (channel == 0 || channel > kMaxLcmChannelBytes) bad("channel length " + std::to_string(channel) + " is not 1.." + std::to_string(kMaxLcmChannelBytes));
    if (channel > size - at - kHeader) bad("channel length " + std::to_string(channel) + " runs past the end of the file");
    if (data > 0x7fffffffull || data > size - at - kHeader - channel)
      bad("data length " + std::to_string(data) + " runs past the end of the file");
    at += kHeader + channel + data;
    ++events;
  }
  return events;
}

}  // namespace pwmerge

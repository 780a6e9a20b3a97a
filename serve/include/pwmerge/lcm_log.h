// pwmerge/lcm_log.h — checks an LCM event log before liblcm replays it.
//
// liblcm 1.3.1's event-log reader trusts the lengths in each event header: a crafted data
// length (0x7fffffff) crashes it, and a corrupt header mid-log just ends the replay, so the
// contexts after it are silently never answered. `serve` therefore walks the whole log first.
//
// Format (LCM's eventlog.c, big-endian): per event a sync word 0xEDA1DA01, an int64 event
// number, an int64 timestamp (microseconds), an int32 channel length, an int32 data length,
// then the channel name and the data.
//
// Contract
//  * check_lcm_log() reads the file in bounded chunks and throws kFormat naming the file and
//    the byte offset of the first event whose sync word, channel length (1..kMaxChannelBytes),
//    data length (at most what is left of the file) or size does not fit; it returns the
//    number of events.
#pragma once

#include <cstdint>
#include <string>

namespace pwmerge {

inline constexpr std::uint32_t kLcmLogSyncWord = 0xEDA1DA01u;
inline constexpr std::uint32_t kMaxLcmChannelBytes = 256;  // LCM_MAX_CHANNEL_NAME_LENGTH is 63; logs stay far below

std::uint64_t check_lcm_log(const std::string& path);

}  // namespace pwmerge

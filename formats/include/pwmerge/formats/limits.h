// pwmerge/formats/limits.h — every limit applied to untrusted input, in one place.
#pragma once

#include <cstddef>
#include <cstdint>

namespace pwmerge::limits {

// safetensors: the reference implementation refuses headers above 100 MB (MAX_HEADER_SIZE).
inline constexpr std::uint64_t kMaxSafetensorsHeaderBytes = 100'000'000;
// Dimensions per tensor. The reference format has no cap; real checkpoints use at most 5.
inline constexpr std::size_t kMaxTensorRank = 8;
// JSON side files (adapter_config.json, index, metadata.json, profiles, manifests).
inline constexpr std::uint64_t kMaxJsonFileBytes = 256ull << 20;
// Nesting depth accepted in any JSON document.
inline constexpr std::size_t kMaxJsonDepth = 64;

}  // namespace pwmerge::limits

// Fuzz target: parse_safetensors on arbitrary bytes. Every input must either throw
// pwmerge::Error or yield a header that keeps every promise of the format rules; anything
// else (another exception, a crash, a sanitizer report, a broken invariant) is a bug.
#include <pwmerge/error.h>
#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/safetensors.h>

#include <cstddef>
#include <cstdint>
#include <span>

namespace {

void require(bool ok) {
  if (!ok) __builtin_trap();
}

void check_header(const pwmerge::SafetensorsHeader& header, std::size_t size) {
  require(header.data_start >= 8 && header.data_start <= size);
  require(header.data_start - 8 <= pwmerge::limits::kMaxSafetensorsHeaderBytes);
  std::uint64_t running = 0;
  for (const auto& t : header.tensors) {
    require(t.name != "__metadata__");
    require(t.shape.size() <= pwmerge::limits::kMaxTensorRank);
    require(t.begin == running && t.end >= t.begin);
    std::uint64_t numel = 1;
    for (const auto d : t.shape) require(!__builtin_mul_overflow(numel, d, &numel));
    require(numel == t.numel());
    std::uint64_t bits = 0;
    require(!__builtin_mul_overflow(numel, pwmerge::dtype_bits(t.dtype), &bits));
    require(bits % 8 == 0 && bits / 8 == t.byte_size());
    running = t.end;
  }
  require(header.data_start + running == size);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::span<const std::byte> bytes(reinterpret_cast<const std::byte*>(data), size);
  try {
    const pwmerge::SafetensorsHeader header = pwmerge::parse_safetensors(bytes, "fuzz.safetensors");
    check_header(header, size);
    // The file-level API agrees with the header, and every tensor view lies inside the image.
    const auto file = pwmerge::SafetensorsFile::from_bytes(bytes, "fuzz.safetensors");
    require(file.tensors().size() == header.tensors.size());
    const auto image = file.file_bytes();
    for (const auto& t : file.tensors()) {
      require(file.find(t.name) == &t);
      const auto view = file.data(t);
      require(view.size() == t.byte_size());
      require(view.data() >= image.data() && view.data() + view.size() <= image.data() + image.size());
    }
  } catch (const pwmerge::Error&) {
    // Refused with a format error: the expected outcome for most inputs.
  }
  return 0;
}

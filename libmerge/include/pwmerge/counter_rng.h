// pwmerge/counter_rng.h — the random numbers of the random operators (dare, della).
//
// A counter-based generator, Philox4x32-10 (Salmon et al., "Parallel random numbers: as easy
// as 1, 2, 3", SC 2011; the Random123 library's reference algorithm): every number is a pure
// function of a key and a counter, so a draw depends only on what it is for, never on which
// thread asks first, in which module order, or how many draws came before. pwmerge keys each
// draw by
//   key     = splitmix64(seed ^ splitmix64(fnv1a64(module name)))   (64 bits: Philox's key)
//   counter = {element index low 32 bits, element index high 32 bits, expert index, space}
// where the element index is the row-major flat index into the matrix merged (a core M_t, or
// dW_t in weight space), the expert index its position in the bank and space 0 for Core Space,
// 1 for weight space and 2 for the KnOTS space. uniform() is the top 53 bits of the first two output words over 2^53:
// a double in [0, 1). The manifest records kCounterRngName with the seed.
//
// Contract: the same (seed, module, expert, space, element) gives the same number on any
// machine and compiler; the functions are pure and thread-safe.
#pragma once

#include <array>
#include <cstdint>
#include <string_view>

namespace pwmerge {

inline constexpr const char* kCounterRngName = "philox4x32-10 keyed by (seed, module, expert, space, element) v1";

using PhiloxCounter = std::array<std::uint32_t, 4>;
using PhiloxKey = std::array<std::uint32_t, 2>;

// The ten-round Philox4x32 bijection of `counter` under `key`.
constexpr PhiloxCounter philox4x32_10(PhiloxCounter c, PhiloxKey k) {
  constexpr std::uint64_t kMul0 = 0xD2511F53u, kMul1 = 0xCD9E8D57u;
  constexpr std::uint32_t kWeyl0 = 0x9E3779B9u, kWeyl1 = 0xBB67AE85u;
  for (int round = 0; round < 10; ++round) {
    const std::uint64_t p0 = kMul0 * c[0], p1 = kMul1 * c[2];
    c = {static_cast<std::uint32_t>(p1 >> 32) ^ c[1] ^ k[0], static_cast<std::uint32_t>(p1),
         static_cast<std::uint32_t>(p0 >> 32) ^ c[3] ^ k[1], static_cast<std::uint32_t>(p0)};
    k = {k[0] + kWeyl0, k[1] + kWeyl1};
  }
  return c;
}

constexpr std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

constexpr std::uint64_t fnv1a64(std::string_view text) {
  std::uint64_t h = 0xCBF29CE484222325ull;
  for (const char c : text) h = (h ^ static_cast<unsigned char>(c)) * 0x100000001B3ull;
  return h;
}

// The draws of one (seed, module, expert, space): uniform(i) for element i.
class CounterStream {
 public:
  CounterStream(std::uint64_t seed, std::string_view module, std::uint64_t expert, std::uint32_t space)
      : expert_(static_cast<std::uint32_t>(expert)), space_(space) {
    const std::uint64_t k = splitmix64(seed ^ splitmix64(fnv1a64(module)));
    key_ = {static_cast<std::uint32_t>(k), static_cast<std::uint32_t>(k >> 32)};
  }
  double uniform(std::uint64_t element) const {
    const PhiloxCounter out = philox4x32_10({static_cast<std::uint32_t>(element), static_cast<std::uint32_t>(element >> 32), expert_, space_}, key_);
    const std::uint64_t bits = ((static_cast<std::uint64_t>(out[0]) << 32) | out[1]) >> 11;
    return static_cast<double>(bits) * 0x1.0p-53;
  }

 private:
  PhiloxKey key_{};
  std::uint32_t expert_, space_;
};

}  // namespace pwmerge

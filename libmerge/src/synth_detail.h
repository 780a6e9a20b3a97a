// Private pieces of the synthetic bank shared by synth.cpp and synth_calib.cpp: the portable
// generator every synthetic value comes from, and which modules carry the task structure.
#pragma once

#include <pwmerge/synth.h>

#include <algorithm>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace pwmerge::detail {

// xoshiro256** seeded through splitmix64: portable, fast, identical on every platform.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) {
    for (auto& s : state_) {
      seed += 0x9E3779B97F4A7C15ull;
      std::uint64_t z = seed;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
      s = z ^ (z >> 31);
    }
  }
  std::uint64_t next() {
    const std::uint64_t result = rotl(state_[1] * 5, 7) * 9;
    const std::uint64_t t = state_[1] << 17;
    state_[2] ^= state_[0];
    state_[3] ^= state_[1];
    state_[1] ^= state_[2];
    state_[0] ^= state_[3];
    state_[2] ^= t;
    state_[3] = rotl(state_[3], 45);
    return result;
  }
  // Uniform in [-1, 1).
  double uniform() { return static_cast<double>(next() >> 11) * 0x1p-52 - 1.0; }
  // Uniform in [0, n) (the modulo bias, below 2^-40 here, does not matter for synthetic data).
  std::uint64_t below(std::uint64_t n) { return next() % n; }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  std::uint64_t state_[4];
};

inline std::uint64_t fnv1a(std::string_view text) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (unsigned char c : text) h = (h ^ c) * 0x100000001b3ull;
  return h;
}

inline Rng rng_for(std::uint64_t seed, std::string_view name, std::uint64_t stream) {
  return Rng(seed * 0x2545F4914F6CDD1Dull ^ fnv1a(name) ^ (stream * 0x9E3779B97F4A7C15ull));
}

inline bool ends_with(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.substr(s.size() - suffix.size()) == suffix;
}

inline bool is_cross_attention_kv(const std::string& module) {
  // action_head.model.transformer_blocks.<even>.attn1.to_{k,v}
  const std::string prefix = "action_head.model.transformer_blocks.";
  if (module.rfind(prefix, 0) != 0) return false;
  const std::size_t block = std::stoul(module.substr(prefix.size()));
  return block % 2 == 0 && (ends_with(module, "attn1.to_k") || ends_with(module, "attn1.to_v"));
}

// The folder name of expert `index`: expert-00, expert-01, ...
// expert-NN, zero-padded to the digits of the bank's last index (at least two), so the names
// sort in index order however many experts there are.
inline std::string synth_expert_name(std::size_t index, std::size_t count) {
  const std::size_t width = std::max<std::size_t>(2, std::to_string(count - 1).size());
  const std::string digits = std::to_string(index);
  return "expert-" + std::string(width - std::min(width, digits.size()), '0') + digits;
}

// Writes the calibration inputs of options.calib_tokens per expert and module (synth.h).
void write_synth_calibration(const std::string& path, std::uint64_t divisor, const SynthOptions& options);

// experiment_cfg/metadata.json of the base (the pre-training embodiments gr1, oxe_droid,
// agibot_genie1) and of a fine-tune on the union of `tasks` (new_embodiment only), as
// Isaac-GR00T writes them (json.dump indent 4).
std::string synth_base_metadata(std::uint64_t seed);
std::string synth_expert_metadata(std::uint64_t seed, const std::vector<std::size_t>& tasks);

}  // namespace pwmerge::detail

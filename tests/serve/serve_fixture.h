// A hand-made bank small enough to check by eye: three experts adapting two key projections
// (blk.0.to_k, blk.2.to_k) of width 6, and the router over them.
#pragma once

#include "merge/bank_fixture.h"

#include <pwmerge/bank.h>
#include <pwmerge/router.h>

#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace pwmerge::test {

inline constexpr const char* kTinyLayers = R"(blk\.[0-9]+\.to_k)";
inline constexpr std::uint64_t kTinyWidth = 6;

struct TinyRoutingBank {
  TempDir dir;
  std::vector<std::string> folders;
  std::vector<std::string> names = {"alpha", "beta", "gamma"};
  std::vector<std::string> layers = {"blk.0.to_k", "blk.2.to_k"};
  std::optional<ExpertBank> bank;
  std::optional<Router> router;
  explicit TinyRoutingBank(const Selection& selection = Selection{});
};

// Deterministic values of a [tokens, width] context, row-major.
std::vector<float> context_values(std::uint64_t tokens, std::uint64_t width, std::uint64_t seed);

}  // namespace pwmerge::test

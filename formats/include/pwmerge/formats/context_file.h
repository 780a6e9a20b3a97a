// pwmerge/formats/context_file.h — routing contexts: the inputs a router scores experts on.
//
// A context file is a safetensors file holding, for one episode,
//   context.<layer>   [P, d_in]  the P token inputs of scoring layer <layer> (a module name)
//   context           [P, d_in]  or one context shared by every scoring layer (what GR00T's
//                                cross-attention key projections all see)
//   mask              [P]        optional, U8 or BOOL, nonzero = valid token
// or, with a leading batch dimension, E episodes: contexts [E, P, d_in], mask [E, P] and
// optional labels [E] (I64: the index of the right expert in the router's input order).
// Context values are F32, F16, BF16 or F64. Nothing else may be in the file.
//
// Contract
//  * open() validates every tensor against the others before any value is read: all contexts
//    batched or none, one P and one E, mask and labels of the matching shapes and dtypes,
//    shared and per-layer contexts not mixed. Errors name the file and the tensor.
//  * episode() decodes one episode to float: memory is one episode, not the file. Values are
//    not range-checked here (the router refuses non-finite values naming the layer).
#pragma once

#include <pwmerge/formats/safetensors.h>

#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

namespace pwmerge {

inline constexpr std::string_view kSharedContextName = "context";
inline constexpr std::string_view kContextPrefix = "context.";

// The tokens one scoring layer sees in one episode, row-major [tokens, width].
struct LayerContext {
  std::string layer;  // empty for the shared context
  std::uint64_t width = 0;
  std::vector<float> values;
  // A caller's buffer of [tokens, width] floats used instead of `values` when not empty (the
  // Python module's numpy arrays, read in place); it must outlive every use of the context.
  std::span<const float> borrowed{};
  std::span<const float> data() const { return borrowed.empty() ? std::span<const float>(values) : borrowed; }
};

struct EpisodeContext {
  std::uint64_t tokens = 0;         // P, padding included
  std::vector<LayerContext> layers;  // one shared entry, or one per layer in name order
  std::vector<std::uint8_t> mask;    // P entries (nonzero = valid), or empty: all valid
  bool shared() const { return layers.size() == 1 && layers.front().layer.empty(); }
  // The context a scoring layer sees: its own, or the shared one; null when there is none.
  const LayerContext* find(const std::string& layer) const;
};

class ContextFile {
 public:
  static ContextFile open(const std::string& path);
  // Move-only: the layer entries point into the file's own tensor list (a move keeps it).
  ContextFile(ContextFile&&) = default;
  ContextFile& operator=(ContextFile&&) = default;
  ContextFile(const ContextFile&) = delete;
  ContextFile& operator=(const ContextFile&) = delete;

  const std::string& path() const { return file_.path(); }
  bool batched() const { return batched_; }
  std::uint64_t episodes() const { return episodes_; }  // 1 when not batched
  std::uint64_t tokens() const { return tokens_; }
  bool shared() const { return layers_.size() == 1 && layers_.front().layer.empty(); }
  // Names of the per-layer contexts (name order), or one empty name for a shared context.
  std::vector<std::string> layer_names() const;
  const std::optional<std::vector<std::int64_t>>& labels() const { return labels_; }

  // Precondition: episode < episodes() (asserted).
  EpisodeContext episode(std::uint64_t episode) const;

 private:
  struct Layer {
    std::string layer;
    const TensorInfo* tensor;
    std::uint64_t width;
  };
  explicit ContextFile(SafetensorsFile file) : file_(std::move(file)) {}
  SafetensorsFile file_;
  bool batched_ = false;
  std::uint64_t episodes_ = 1;
  std::uint64_t tokens_ = 0;
  std::vector<Layer> layers_;
  const TensorInfo* mask_ = nullptr;
  std::optional<std::vector<std::int64_t>> labels_;
};

}  // namespace pwmerge

// What the compiler writes, planned before any module is merged: the tensors of each output
// file in file order and which bank module each one comes from. Shapes must be known up front
// because a safetensors header precedes the data.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/safetensors.h>
#include <pwmerge/formats/safetensors_writer.h>
#include <pwmerge/manifest.h>

#include <functional>
#include <map>
#include <string>
#include <vector>

namespace pwmerge::detail {

using ModulesByTensor = std::map<std::string, const BankModule*, std::less<>>;  // a tree: names come from files

// One base shard as the checkpoint output holds it: the base's tensor order, adapted tensors
// in the output dtype, every other tensor as the base has it.
struct ShardPlan {
  std::vector<TensorPlan> tensors;
  std::vector<const BankModule*> merged;  // per tensor: the module merged into it, or null (copied)
  std::vector<std::size_t> merged_positions;  // tensors with a module, in file order
  bool dtype_changed = false;  // some tensor is written in another dtype than the base's
  bool copied_whole() const { return merged_positions.empty(); }
  std::uint64_t data_bytes() const;
};
ShardPlan plan_shard(const SafetensorsFile& shard, const ModulesByTensor& modules, OutputDtype dtype);

// The merged adapter's adapter_model.safetensors: lora_A [k, in] and lora_B [out, k] (PEFT's
// Linear layout, the transposes for Conv1D) of every module of planned rank k > 0, in the
// reference writer's order.
struct AdapterPlan {
  std::vector<TensorPlan> tensors;
  std::map<std::string, std::pair<std::size_t, bool>, std::less<>> tensor_module;  // tensor -> (module index, is lora_A)
  std::vector<std::size_t> module_order;  // modules in the order the file first needs them
  std::vector<std::size_t> rank_zero;     // modules left out (no update)
  bool fan_in_fan_out = false;
};
// kUsage when no module is adapted or every planned rank is 0; kUnsupported when the bank mixes
// fan_in_fan_out and regular modules (one PEFT adapter holds one layout).
AdapterPlan plan_adapter(const std::vector<BankModule>& modules, const std::function<std::int64_t(const BankModule&)>& planned_rank);

}  // namespace pwmerge::detail

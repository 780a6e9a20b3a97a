#include "output_plan.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/peft.h>

namespace pwmerge::detail {
namespace {

Dtype resolve_dtype(OutputDtype requested, Dtype base) {
  switch (requested) {
    case OutputDtype::kBase: return base;
    case OutputDtype::kF32: return Dtype::kF32;
    case OutputDtype::kBF16: return Dtype::kBF16;
    case OutputDtype::kF16: return Dtype::kF16;
  }
  return base;
}

}  // namespace

std::uint64_t ShardPlan::data_bytes() const {
  std::uint64_t total = 0;
  for (const auto& t : tensors) total += t.byte_size();
  return total;
}

ShardPlan plan_shard(const SafetensorsFile& shard, const ModulesByTensor& modules, OutputDtype dtype) {
  ShardPlan plan;
  for (std::size_t i = 0; i < shard.tensors().size(); ++i) {
    const TensorInfo& t = shard.tensors()[i];
    const auto it = modules.find(t.name);
    const BankModule* module = it == modules.end() ? nullptr : it->second;
    const Dtype out = module ? resolve_dtype(dtype, t.dtype) : t.dtype;
    plan.tensors.push_back({t.name, out, t.shape});
    plan.merged.push_back(module);
    if (module) plan.merged_positions.push_back(i);
    plan.dtype_changed = plan.dtype_changed || out != t.dtype;
  }
  return plan;
}

AdapterPlan plan_adapter(const std::vector<BankModule>& modules, const std::function<std::int64_t(const BankModule&)>& planned_rank) {
  if (modules.empty()) throw_error(ErrorCategory::kUsage, "", "the experts adapt no module; there is nothing to merge");
  AdapterPlan plan;
  plan.fan_in_fan_out = modules.front().fan_in_fan_out;
  for (const auto& m : modules)
    if (m.fan_in_fan_out != plan.fan_in_fan_out)
      throw_error(ErrorCategory::kUnsupported, m.module, "mixes fan_in_fan_out and regular modules; one PEFT adapter cannot hold both");
  for (std::size_t i = 0; i < modules.size(); ++i) {
    const BankModule& m = modules[i];
    const auto k = static_cast<std::uint64_t>(planned_rank(m));
    if (k == 0) {  // no update here (a sparse selection of experts): PEFT has no rank-0 LoRA
      plan.rank_zero.push_back(i);
      continue;
    }
    const std::uint64_t out = plan.fan_in_fan_out ? m.cols : m.rows, in = plan.fan_in_fan_out ? m.rows : m.cols;
    const std::string prefix = std::string(kPeftKeyPrefix) + m.module;
    plan.tensors.push_back({prefix + ".lora_A.weight", Dtype::kF32, {k, in}});
    plan.tensors.push_back({prefix + ".lora_B.weight", Dtype::kF32, {out, k}});
    plan.tensor_module[prefix + ".lora_A.weight"] = {i, true};
    plan.tensor_module[prefix + ".lora_B.weight"] = {i, false};
  }
  if (plan.tensors.empty()) throw_error(ErrorCategory::kUsage, "", "the merged update is zero in every module; there is no adapter to write");
  plan.tensors = reference_order(std::move(plan.tensors));
  std::vector<bool> ordered(modules.size(), false);
  for (const auto& t : plan.tensors) {
    const std::size_t mi = plan.tensor_module.at(t.name).first;
    if (!ordered[mi]) {
      ordered[mi] = true;
      plan.module_order.push_back(mi);
    }
  }
  return plan;
}

}  // namespace pwmerge::detail

#include "merge/bank_fixture.h"

#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/gr00t_metadata.h>

#include <filesystem>

namespace pwmerge::test {
namespace fs = std::filesystem;

Json lora_config(std::uint64_t r, double alpha, const std::vector<std::string>& targets) {
  return Json{{"peft_type", "LORA"}, {"r", r}, {"lora_alpha", alpha}, {"target_modules", targets}, {"bias", "none"}};
}

std::string write_expert(const std::string& dir, const ExpertSpec& spec) {
  const std::string folder = dir + "/" + spec.name;
  fs::create_directories(folder);
  write_file(folder + "/adapter_config.json", spec.config.dump(2));
  std::vector<NamedTensor> tensors;
  for (const auto& [module, ab] : spec.factors) {
    tensors.push_back(matrix_tensor("base_model.model." + module + ".lora_A.weight", ab.first));
    tensors.push_back(matrix_tensor("base_model.model." + module + ".lora_B.weight", ab.second));
  }
  write_safetensors(folder + "/adapter_model.safetensors", tensors);
  if (!spec.metadata.empty()) write_file(folder + "/" + std::string(kGr00tMetadataPath), spec.metadata);
  return folder;
}

std::string write_base(const std::string& folder, const BaseSpec& spec) {
  fs::create_directories(folder);
  std::vector<NamedTensor> first, second;
  for (const auto& [name, m] : spec.weights)
    (spec.sharded && name.find("frozen") != std::string::npos ? second : first).push_back(matrix_tensor(name, m, spec.dtype));
  if (spec.sharded) {
    write_safetensors(folder + "/" + shard_file_name(1, 2), first);
    write_safetensors(folder + "/" + shard_file_name(2, 2), second);
    std::vector<std::pair<std::string, std::string>> map;
    std::uint64_t total = 0;
    for (const auto& t : first) map.emplace_back(t.name, shard_file_name(1, 2)), total += t.bytes.size();
    for (const auto& t : second) map.emplace_back(t.name, shard_file_name(2, 2)), total += t.bytes.size();
    write_file(folder + "/model.safetensors.index.json", make_index_json(total, map));
  } else {
    write_safetensors(folder + "/model.safetensors", first);
  }
  write_file(folder + "/config.json", std::string("{\"model_type\": \"test\"}\n"));
  if (!spec.metadata.empty()) write_file(folder + "/" + std::string(kGr00tMetadataPath), spec.metadata);
  return folder;
}

std::string tiny_metadata(double q99) {
  Json stats = {{"max", {1.0, 2.0}}, {"min", {-1.0, -2.0}}, {"mean", {0.0, 0.1}}, {"std", {0.5, 0.6}}, {"q01", {-0.9, -1.9}}, {"q99", {q99, 1.9}}};
  Json entry = {{"statistics", {{"state", {{"arm", stats}}}, {"action", {{"arm", stats}}}}}, {"modalities", Json::object()},
                {"embodiment_tag", "new_embodiment"}};
  return Json{{"new_embodiment", entry}}.dump(4);
}

ExpertBank one_module_bank(const std::string& dir, int experts, std::uint64_t seed) {
  std::vector<PeftAdapter> adapters;
  for (int t = 0; t < experts; ++t) {
    ExpertSpec e{"e" + std::to_string(t), lora_config(3, 6, {"q"}), {}, tiny_metadata()};
    const auto s = seed + static_cast<std::uint64_t>(t);
    e.factors["blk.q"] = {random_matrix(3, 14, s), random_matrix(12, 3, s + 10)};
    adapters.push_back(PeftAdapter::open(write_expert(dir + "/experts", e)));
  }
  return ExpertBank::build(std::move(adapters), nullptr);
}

}  // namespace pwmerge::test

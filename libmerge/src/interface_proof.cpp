#include "interface_proof.h"

#include <pwmerge/formats/sha256.h>

namespace pwmerge::detail {

std::vector<std::string> frozen_tensor_problems(const InterfaceProfile& profile, const Checkpoint& base, const Checkpoint& output,
                                                std::size_t* checked) {
  std::vector<std::string> problems;
  for (const auto& shard : base.shards())
    for (const auto& t : shard.tensors()) {
      if (!profile.is_frozen_tensor(t.name)) continue;
      if (checked) *checked += 1;
      const TensorLocation* o = output.find(t.name);
      if (!o) problems.push_back("frozen tensor " + t.name + " is missing from the output");
      else if (!same_tensor(base, base.at(t.name), output, *o)) problems.push_back("frozen tensor " + t.name + " differs from the base");
    }
  return problems;
}

std::vector<std::string> frozen_lora_problems(const InterfaceProfile& profile, const std::vector<std::string>& adapted_tensors) {
  std::vector<std::string> problems;
  for (const auto& tensor : adapted_tensors)
    if (profile.is_frozen_tensor(tensor)) problems.push_back("the adapter puts a LoRA on frozen tensor " + tensor);
  return problems;
}

std::vector<std::string> frozen_file_problems(const std::filesystem::path& file, const std::string& name, const std::string& digest,
                                              const std::string& what) {
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) return {"frozen file " + name + " is missing from the output"};
  if (sha256_file(file.string()) != digest) return {"frozen file " + name + " differs from the " + what};
  return {};
}

}  // namespace pwmerge::detail

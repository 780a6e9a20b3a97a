// The checks that prove an output kept the frozen action interface, written once for the
// compiler (before it commits an output) and verify (on an output at rest). Each returns one
// problem line per finding; an empty list is the proof.
#pragma once

#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/interface.h>

#include <filesystem>
#include <string>
#include <vector>

namespace pwmerge::detail {

// Every frozen tensor of `base` is in `output` with the same dtype, shape and bytes.
std::vector<std::string> frozen_tensor_problems(const InterfaceProfile& profile, const Checkpoint& base, const Checkpoint& output,
                                                std::size_t* checked = nullptr);

// No adapted module (named by its base tensor, "<module>.weight") is a frozen tensor.
std::vector<std::string> frozen_lora_problems(const InterfaceProfile& profile, const std::vector<std::string>& adapted_tensors);

// `file` exists and has the sha256 `digest`; `what` says whose copy it should be.
std::vector<std::string> frozen_file_problems(const std::filesystem::path& file, const std::string& name, const std::string& digest,
                                              const std::string& what);

}  // namespace pwmerge::detail

// pwmerge/interface.h — the frozen action interface of a policy checkpoint.
//
// A profile names what a merge must never change: tensor-name globs ('*' any run of
// characters, '?' one character) and files relative to the checkpoint folder. The built-in
// profile "gr00t-n1.5" freezes the action encoder, action decoder and state encoder of the
// flow-matching action head and the normalization statistics (experiment_cfg/metadata.json),
// because merged policies whose action interface drifts fall apart (PolicyWeave, Sec. 2.1).
//
// User profiles are JSON files:
//   {"name": "my-vla", "frozen_tensors": ["action_head.proj.*"], "frozen_files": ["stats.json"]}
//
// Contract
//  * resolve_profile(): "none" -> empty profile; "gr00t-n1.5" -> built in; "auto" -> gr00t-n1.5
//    when the base (or, without a base, an expert) looks like GR00T, else none; anything else
//    is a profile file path (kConfig errors name the file and the field).
//  * check_experts() throws kInterface naming the expert and the tensor or statistic when an
//    expert puts a LoRA on a frozen tensor, saves a replacement of one (modules_to_save), or
//    carries a frozen file that differs from the base's (without a base: the first expert's) or lacks it.
//  * frozen_tensor_digests() hashes every frozen tensor of a checkpoint (dtype, shape, bytes):
//    the proof recorded in manifests and re-checked by verify.
#pragma once

#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/peft.h>

#include <optional>
#include <string>
#include <vector>

namespace pwmerge {

struct InterfaceProfile {
  std::string name = "none";
  std::vector<std::string> frozen_tensors;  // globs
  std::vector<std::string> frozen_files;    // relative paths

  bool empty() const { return frozen_tensors.empty() && frozen_files.empty(); }
  bool is_frozen_tensor(std::string_view tensor_name) const;
  Json to_json() const;
};

bool glob_match(std::string_view pattern, std::string_view text);

InterfaceProfile builtin_gr00t_n15_profile();
InterfaceProfile parse_profile(const Json& document, const std::string& source);
// `spec` is auto | none | gr00t-n1.5 | FILE.
InterfaceProfile resolve_profile(const std::string& spec, const std::string* base_folder,
                                 const std::vector<const PeftAdapter*>& experts);

void check_experts(const InterfaceProfile& profile, const std::string* base_folder, const Checkpoint* base,
                   const std::vector<const PeftAdapter*>& experts);

struct FrozenDigest {
  std::string name;  // tensor name or relative file path
  std::string sha256;
  Json to_json() const;
};
// Tensors: sha256 over "dtype|shape|" followed by the raw bytes, so a dtype or shape change
// with equal bytes is still caught. Files: sha256 of the file.
std::vector<FrozenDigest> frozen_tensor_digests(const InterfaceProfile& profile, const Checkpoint& checkpoint);
// Whether two tensors have the same dtype, shape and bytes (read in chunks, not mapped).
bool same_tensor(const Checkpoint& a, const TensorLocation& ta, const Checkpoint& b, const TensorLocation& tb);
std::vector<FrozenDigest> frozen_file_digests(const InterfaceProfile& profile, const std::string& folder);

}  // namespace pwmerge

// pwmerge/interface.h — the frozen action interface of a policy checkpoint.
//
// A profile names what a merge must never change: tensor-name globs ('*' any run of
// characters, '?' one character) and files relative to the checkpoint folder. The built-in
// profile "gr00t-n1.5" freezes the action encoder, action decoder and state encoder of the
// flow-matching action head and the normalization statistics (experiment_cfg/metadata.json),
// because merged policies whose action interface drifts fall apart (PolicyWeave, Sec. 2.1).
//
// The rule for real fine-tunes: frozen *tensors* belong to the base and no expert may change
// them; frozen *files* describe what the experts were post-trained under (a fine-tune writes
// its own dataset's normalization, the base's file lists the pre-training embodiments), so
// every expert must carry the same file, by value, and the output carries that file. Only
// where no expert carries a frozen file does the output keep the base's.
//
// User profiles are JSON files:
//   {"name": "my-vla", "frozen_tensors": ["action_head.proj.*"], "frozen_files": ["stats.json"]}
//
// Contract
//  * resolve_profile(): "none" -> empty profile; "gr00t-n1.5" -> built in; "auto" -> gr00t-n1.5
//    when the base or an expert carries experiment_cfg/metadata.json, else none; anything else
//    is a profile file path (kConfig errors name the file and the field).
//  * compare_frozen_files() reports, per frozen file, which experts carry it and the first
//    expert whose copy differs from the first carrier's: JSON files by value (key order and
//    whitespace free, numbers exact; experiment_cfg/metadata.json validated as GR00T metadata),
//    other files byte for byte.
//  * check_experts() throws kInterface naming the expert and the tensor or statistic when an
//    expert puts a LoRA on a frozen tensor, saves a replacement of one (modules_to_save), lacks
//    a frozen file that other experts carry, or carries one that differs from another expert's.
//  * choose_frozen_files() names the copy an output carries: the first carrier's file when any
//    expert carries it ("experts"), else the base's ("base"); files neither has are left out.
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

// auto, none or gr00t-n1.5: a spec resolve_profile() knows by name (anything else is a file).
bool is_builtin_profile_spec(std::string_view spec);

InterfaceProfile builtin_gr00t_n15_profile();
InterfaceProfile parse_profile(const InputJson& document, const std::string& source);
// `spec` is auto | none | gr00t-n1.5 | FILE.
InterfaceProfile resolve_profile(const std::string& spec, const std::string* base_folder,
                                 const std::vector<const PeftAdapter*>& experts);

// How the experts' copies of one frozen file agree.
struct FrozenFileAgreement {
  std::string file;                       // relative path
  std::vector<std::size_t> carriers;      // experts that carry it, in expert order
  std::optional<std::size_t> missing;     // the first expert without it while others carry it
  std::optional<std::size_t> differing;   // the first expert whose copy differs from carriers[0]'s
  std::string difference;                 // where it differs (a JSON path), when differing
  bool shared() const { return !missing && !differing; }
};
std::vector<FrozenFileAgreement> compare_frozen_files(const InterfaceProfile& profile, const std::vector<const PeftAdapter*>& experts);

// `base` may be null (adapter output without a base).
void check_experts(const InterfaceProfile& profile, const Checkpoint* base, const std::vector<const PeftAdapter*>& experts);

enum class FrozenFileSource { kExperts, kBase };
const char* frozen_file_source_name(FrozenFileSource source);  // "experts" | "base"
struct FrozenFileChoice {
  std::string file;  // relative path inside the output
  FrozenFileSource source = FrozenFileSource::kBase;
  std::string path;  // the file that is copied: the first carrier's, or the base's
};
std::vector<FrozenFileChoice> choose_frozen_files(const InterfaceProfile& profile, const std::string* base_folder,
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

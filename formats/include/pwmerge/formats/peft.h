// pwmerge/formats/peft.h — PEFT LoRA adapter folders.
//
// Folder: adapter_config.json + adapter_model.safetensors (as PeftModel.save_pretrained
// writes them; the GR00T fine-tuning script adds experiment_cfg/metadata.json).
//
// Tensor keys (prefix "base_model.model." optional, adapter name optional):
//   <module>.lora_A[.<adapter>].weight   [r, in_features]
//   <module>.lora_B[.<adapter>].weight   [out_features, r]
//   <module>.lora_B[.<adapter>].bias     lora_bias (refused for merging)
//   <module>.lora_magnitude_vector...    DoRA      (refused for merging)
//   <module>.lora_embedding_{A,B}...     embedding LoRA (refused for merging)
//   anything else                        a full saved tensor (modules_to_save, trained bias)
// A 4-D lora_A is a convolution LoRA (refused for merging).
//
// The update of one module is  dW = scale * B @ A  with  scale = alpha / r, or alpha / sqrt(r)
// with use_rslora, where r and alpha come from rank_pattern / alpha_pattern when a pattern P
// matches the module key K as the regex (.*\.)?(P)$ (first pattern in file order wins). With
// fan_in_fan_out the base weight is stored [in, out] and the update is transposed.
//
// Contract
//  * parse_adapter_config() validates every field that changes the update and tolerates unknown
//    or absent keys (defaults of LoraConfig). Errors are kConfig naming the file and the field.
//  * PeftAdapter::open() maps the weights read-only and validates the structure (pairs, shapes,
//    ranks against the config, target_modules selecting every adapted module). Constructs that
//    pwmerge can read but not merge exactly are listed in unsupported(), so `inspect` can show
//    them; require_mergeable() throws the first of them (kUnsupported, naming the tensor).
#pragma once

#include <pwmerge/formats/json.h>
#include <pwmerge/formats/key_patterns.h>
#include <pwmerge/formats/pattern.h>
#include <pwmerge/formats/safetensors.h>

#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace pwmerge {

inline constexpr std::string_view kAdapterConfigName = "adapter_config.json";
inline constexpr std::string_view kAdapterWeightsName = "adapter_model.safetensors";
inline constexpr std::string_view kPeftKeyPrefix = "base_model.model.";

enum class LoraBias { kNone, kAll, kLoraOnly };

// A PEFT module selector: target_modules / exclude_modules (list of names, one regex, or the
// "all-linear" shorthand).
struct ModuleSelector {
  enum class Kind { kNone, kList, kRegex, kAllLinear } kind = Kind::kNone;
  std::vector<std::string> names;  // file order
  KeyPatterns name_index;          // `names`, looked up per dotted suffix
  std::string regex;
  std::optional<Pattern> compiled;  // `regex`, compiled once (RE2, linear time)
  bool matches(std::string_view module) const;
};

struct AdapterConfig {
  std::string source;  // the file it came from, for messages
  std::uint64_t r = 8;
  double lora_alpha = 8;
  bool use_rslora = false;
  bool use_dora = false;
  bool fan_in_fan_out = false;
  bool lora_bias = false;
  LoraBias bias = LoraBias::kNone;
  ModuleSelector target_modules;
  ModuleSelector exclude_modules;
  std::optional<std::vector<std::int64_t>> layers_to_transform;  // sorted
  std::vector<std::string> layers_pattern;
  std::vector<std::pair<std::string, std::uint64_t>> rank_pattern;  // file order
  std::vector<std::pair<std::string, double>> alpha_pattern;        // file order
  // The patterns above as PEFT applies them (first in file order wins): rank/alpha P as
  // (.*\.)?(P) matched whole, layers_pattern L as re.match(.*\.L\.(\d+)\.).
  KeyPatterns rank_keys, alpha_keys;
  std::vector<Pattern> layer_matchers;
  std::vector<std::string> modules_to_save;
  KeyPatterns saved_index;  // modules_to_save, looked up per dotted suffix
  std::string init_lora_weights = "true";
  std::string peft_type = "LORA";
  std::string task_type;
  std::string base_model_name_or_path;

  // Whether PEFT would have put a LoRA on `module` (target, exclude and layer rules).
  bool targets(std::string_view module) const;
  std::uint64_t rank_for(std::string_view module) const;
  double alpha_for(std::string_view module) const;
  // alpha/r or alpha/sqrt(r), with the per-module patterns applied.
  double scale_for(std::string_view module) const;
  // Whether a modules_to_save entry covers the tensor `name` (entry equals, or is a dotted
  // suffix of, the tensor's module path).
  bool saves_module_of(std::string_view tensor_name) const;
};

AdapterConfig parse_adapter_config(const Json& config, const std::string& source);
AdapterConfig read_adapter_config(const std::string& path);

// The adapter_config.json of an adapter whose factors are stored at scale 1 (a merged one):
// r = lora_alpha = the most common rank (the lowest on equal counts), and rank_pattern =
// alpha_pattern = an escaped whole-name pattern for each module of another rank; targets are
// the module names, sorted; base_model_name_or_path and task_type are taken from `like`
// (the first expert's config). parse_adapter_config() reads it back to these ranks, scale 1.
Json scale_one_adapter_config(std::vector<std::pair<std::string, std::int64_t>> module_ranks, bool fan_in_fan_out, const AdapterConfig& like);

struct LoraModule {
  std::string module;        // key without the PEFT prefix, e.g. action_head.model...attn1.to_k
  const TensorInfo* a = nullptr;  // [r, in]
  const TensorInfo* b = nullptr;  // [out, r]
  std::uint64_t rank() const { return a->shape[0]; }
};

struct SavedTensor {
  std::string name;  // base checkpoint key (prefix stripped), e.g. classifier.weight
  const TensorInfo* tensor = nullptr;
};

struct AdapterProblem {
  std::string tensor;   // key in the file, or empty
  std::string message;  // what pwmerge cannot merge, and why
};

// An expert's name when the user gives none: the folder's base name, except that a trainer's
// `checkpoint-<step>` folder is named "<run>-checkpoint-<step>" after its run folder, so that
// equal steps of different runs do not collide.
std::string default_expert_name(const std::string& folder);
// Names travel into manifests, routing decisions and calibration tensor names: a letter or
// digit, then letters, digits, '.', '_' or '-', at most 128 characters.
bool is_safe_expert_name(std::string_view name);

class PeftAdapter {
 public:
  // `name` "" = default_expert_name(folder). An unsafe name is kUsage.
  static PeftAdapter open(const std::string& folder, std::string name = {});
  PeftAdapter(PeftAdapter&&) = default;
  PeftAdapter& operator=(PeftAdapter&&) = default;
  PeftAdapter(const PeftAdapter&) = delete;
  PeftAdapter& operator=(const PeftAdapter&) = delete;

  const std::string& folder() const { return folder_; }
  const std::string& name() const { return name_; }  // as given, else default_expert_name()
  const AdapterConfig& config() const { return config_; }
  const SafetensorsFile& weights() const { return weights_; }
  const std::vector<LoraModule>& modules() const { return modules_; }  // sorted by module
  const std::vector<SavedTensor>& saved_tensors() const { return saved_; }
  const std::vector<AdapterProblem>& unsupported() const { return unsupported_; }
  const std::string& adapter_name() const { return adapter_name_; }  // "" when keys carry none

  void require_mergeable() const;
  const LoraModule* find(std::string_view module) const;

 private:
  PeftAdapter(std::string folder, AdapterConfig config, SafetensorsFile weights);
  std::string folder_;
  std::string name_;
  AdapterConfig config_;
  SafetensorsFile weights_;
  std::vector<LoraModule> modules_;
  std::vector<SavedTensor> saved_;
  std::vector<AdapterProblem> unsupported_;
  std::string adapter_name_;
};

}  // namespace pwmerge

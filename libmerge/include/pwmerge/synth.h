// pwmerge/synth.h — synthetic GR00T-N1.5-shaped banks for examples, tests and benchmarks.
//
// synthesize() writes what a user of Isaac-GR00T has on disk:
//   OUT/base/      config.json, model-0000{1,2,3}-of-00003.safetensors + index,
//                  experiment_cfg/metadata.json with the pre-training embodiments only
//                  (gr1, oxe_droid, agibot_genie1; no new_embodiment)
//   OUT/experts/expert-NN/   (NN zero-padded to the digits of the last index, at least two)
//                  a fine-tuning run folder: adapter_config.json (PEFT 0.17's full
//                  field set, target_modules shortened to suffixes as PEFT stores >= 20
//                  targets), adapter_model.safetensors (F32 factors, keys base_model.model.
//                  <module>.lora_{A,B}.weight), README.md, experiment_cfg/metadata.json
//                  (new_embodiment only), trainer_state.json, and checkpoint-2000/ holding
//                  the same adapter, metadata and trainer state.
// With a shared interface (the default) every expert carries one metadata file whose
// statistics are computed from the union of all tasks' synthetic trajectories; with
// kTaskSpecific each carries its own task's statistics and saves its trained action encoder
// and decoder whole (modules_to_save), so merging it is refused.
// Layouts: all-linear (default) adapts the paper's 120 modules (q, k, v, out, ff of 16 DiT and
// 4 VL self-attention blocks); qkv the public fine-tuning script's 60 (to_q, to_k, to_v).
// Profiles: "gr00t-n1.5" has the real names and shapes of the N1.5 action head
// (formats.md section 3); "gr00t-n1.5-tiny" keeps every name and divides every width by 16.
// Shard 3 holds only the frozen, category-specific action interface and the embeddings, so
// a merge never needs to rewrite it.
//
// Task structure (so routing has something real to find): the 2048-wide vision-language
// context space (128 wide in tiny) holds one 8-dimensional task subspace per expert, built
// from 4 directions shared by a group of three consecutive experts (as LIBERO tasks share
// objects) and 4 directions of its own. Each expert's lora_A rows on the cross-attention
// key/value projections (even DiT blocks, attn1.to_k / attn1.to_v) lie in its task subspace
// (plus 5% isotropic noise); every other factor is uniform noise of matching scale.
// With contexts > 0, OUT/contexts.safetensors holds that many routing episodes (the batched
// context file format of formats/context_file.h): a shared `context` [E, P, w] of vision-language
// tokens, `mask` [E, P] and `labels` [E], episode i belonging to expert i mod K. Each episode's
// valid tokens (between P/2 and P; P = 300 full size, 24 tiny) mix tokens of its task subspace
// (35-65%, drawn per episode), of the 4 directions its group shares (20%: they cannot tell
// group members apart), of one distractor task (the rest up to 90%; a sibling in the group
// half of the time, so some scenes mislead a router) and isotropic background (10%), each
// with a little isotropic noise. Padding tokens hold large
// values, so a router that ignored the mask would be visibly wrong.
// Everything is deterministic for a seed (a portable xoshiro256** generator, no libm calls).
//
// Calibration inputs (calib_tokens > 0, SSR-Merge): OUT/calib.safetensors holds, for every
// adapted module and every expert, calib.<module>.<expert> [calib_tokens, d_in] in the base
// dtype (formats/calibration.h), drawn consistently with the task structure. Where the input
// is the vision-language context (cross-attention to_k / to_v, VL self-attention to_q / to_k /
// to_v), expert t's tokens lie in its task subspace; every other layer's tokens lie in an
// 8-dimensional subspace drawn per (module, expert). Both get isotropic noise of about 9% of
// the energy, so each expert's states occupy their own region of every layer's input space.
#pragma once

#include <pwmerge/formats/dtype.h>
#include <pwmerge/formats/safetensors.h>

#include <Eigen/Dense>

#include <string>
#include <vector>

namespace pwmerge {

// Up to 256 experts: the size of the adapter libraries routing studies use.
inline constexpr std::size_t kMaxSynthExperts = 256;

enum class SynthLayout { kAllLinear, kQkv };
// kShared: one normalization for every expert (what merging needs); kTaskSpecific: the paper's
// ablation bank, each expert with its own statistics and a trained action encoder/decoder.
enum class SynthInterface { kShared, kTaskSpecific };

struct SynthOptions {
  std::string profile = "gr00t-n1.5-tiny";  // gr00t-n1.5 | gr00t-n1.5-tiny
  std::size_t experts = 4;  // 1 .. kMaxSynthExperts
  std::uint64_t rank = 8;
  double alpha = 16;
  SynthLayout layout = SynthLayout::kAllLinear;
  SynthInterface interface = SynthInterface::kShared;
  Dtype base_dtype = Dtype::kBF16;  // F32 or BF16
  std::uint64_t seed = 0;
  std::size_t contexts = 0;  // routing episodes written to OUT/contexts.safetensors
  std::string out_dir;
  bool force = false;
  std::uint64_t calib_tokens = 0;  // tokens per expert and module in OUT/calib.safetensors; 0 = none

  bool is_valid(std::string* error) const;
};

struct SynthTensor {
  std::string name;
  Shape shape;
  std::size_t shard;  // 0-based
};

// Width divisor of a profile (1 or 16); throws kUsage for an unknown profile name.
std::uint64_t profile_divisor(const std::string& profile);
std::vector<SynthTensor> gr00t_action_head_tensors(std::uint64_t divisor);
// The adapted modules of a layout, in a fixed order (all-linear: 120, qkv: 60).
std::vector<std::string> gr00t_adapted_modules(SynthLayout layout);
// Orthonormal basis (context width x 8) of expert t's task subspace.
Eigen::MatrixXd synth_task_basis(std::uint64_t divisor, std::size_t expert, std::uint64_t seed);

struct SynthReport {
  std::string base_dir;
  std::vector<std::string> expert_dirs;
  std::uint64_t base_tensor_bytes = 0;
  std::size_t adapted_modules = 0;
  std::string contexts_file;  // empty without contexts
  std::string calib_file;  // empty without calib_tokens
};

inline constexpr std::string_view kSynthContextsName = "contexts.safetensors";

SynthReport synthesize(const SynthOptions& options);

}  // namespace pwmerge

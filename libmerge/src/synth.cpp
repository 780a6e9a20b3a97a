#include <pwmerge/synth.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/formats/safetensors_writer.h>

#include "synth_detail.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <set>

namespace pwmerge {
namespace fs = std::filesystem;
using detail::ends_with;
using detail::is_cross_attention_kv;
using detail::Rng;
using detail::rng_for;
namespace {

constexpr std::size_t kTaskDims = 8;
constexpr std::size_t kSharedDims = 4;
constexpr std::size_t kGroupSize = 3;
constexpr std::size_t kDitBlocks = 16;
constexpr std::size_t kVlBlocks = 4;
constexpr std::size_t kCategories = 32;
constexpr std::uint64_t kFinalStep = 2000;  // one saved checkpoint, at the last step
constexpr std::uint64_t kLogSteps = 500;

struct Widths {
  std::uint64_t hidden, context, ff, vl_ff, out, timestep, positions;
  explicit Widths(std::uint64_t d)
      : hidden(1536 / d), context(2048 / d), ff(6144 / d), vl_ff(8192 / d), out(1024 / d), timestep(256 / d), positions(1024 / d) {}
};


// Initial value of a base tensor element: the scale mimics a trained network's statistics.
double base_scale(const SynthTensor& t) {
  if (ends_with(t.name, ".bias") || ends_with(t.name, ".b")) return 0.01;
  if (t.name.find("norm") != std::string::npos && t.shape.size() == 1) return 0.05;
  if (t.name.find("future_tokens") != std::string::npos || t.name.find("position_embedding") != std::string::npos) return 0.02;
  const std::uint64_t fan_in = t.shape.size() == 3 ? t.shape[1] : t.shape.back();
  return std::sqrt(3.0 / static_cast<double>(fan_in));
}

// The values of a base tensor, before rounding to the base dtype.
std::vector<float> base_values(const SynthTensor& t, std::uint64_t seed) {
  const double scale = base_scale(t);
  const bool layer_norm_weight = t.name.find("norm") != std::string::npos && ends_with(t.name, ".weight") && t.shape.size() == 1;
  Rng rng = rng_for(seed, t.name, 0);
  std::vector<float> out(static_cast<std::size_t>(checked_numel(t.shape, t.name)));
  for (auto& v : out) v = static_cast<float>((layer_norm_weight ? 1.0 : 0.0) + scale * rng.uniform());
  return out;
}

void write_base_shards(const std::string& base_dir, std::uint64_t divisor, const SynthOptions& options, SynthReport& report) {
  const auto tensors = gr00t_action_head_tensors(divisor);
  std::size_t shard_count = 0;
  for (const auto& t : tensors) shard_count = std::max(shard_count, t.shard + 1);
  std::vector<std::pair<std::string, std::string>> weight_map;
  std::uint64_t total = 0;
  const unsigned bytes_per = dtype_bits(options.base_dtype) / 8;
  for (std::size_t s = 0; s < shard_count; ++s) {
    std::vector<TensorPlan> plans;
    std::vector<const SynthTensor*> by_plan;
    for (const auto& t : tensors)
      if (t.shard == s) plans.push_back({t.name, options.base_dtype, t.shape});
    plans = reference_order(std::move(plans));
    const std::string shard_name = shard_file_name(s + 1, shard_count);
    SafetensorsWriter writer((fs::path(base_dir) / shard_name).string(), plans);
    for (const auto& plan : writer.tensors()) {
      const SynthTensor& t = *std::find_if(tensors.begin(), tensors.end(), [&](const SynthTensor& x) { return x.name == plan.name; });
      const std::vector<float> values = base_values(t, options.seed);
      const std::size_t n = values.size();
      std::vector<std::byte> bytes(n * bytes_per);
      for (std::size_t i = 0; i < n; ++i) {
        const float v = values[i];
        if (options.base_dtype == Dtype::kBF16) {
          const std::uint16_t h = float_to_bf16(v);
          std::memcpy(bytes.data() + 2 * i, &h, 2);
        } else {
          std::memcpy(bytes.data() + 4 * i, &v, 4);
        }
      }
      writer.write_tensor(t.name, bytes);
      weight_map.emplace_back(t.name, shard_name);
      total += bytes.size();
    }
    writer.finish();
  }
  write_text_file((fs::path(base_dir) / kIndexFileName).string(), make_index_json(total, weight_map));
  report.base_tensor_bytes = total;
}

std::string config_json(std::uint64_t divisor, Dtype dtype) {
  const Widths w(divisor);
  Json dit = {{"num_layers", kDitBlocks}, {"num_attention_heads", 32}, {"attention_head_dim", w.hidden / 32},
              {"cross_attention_dim", w.context}, {"output_dim", w.out}, {"interleave_self_attention", true},
              {"norm_type", "ada_norm"}, {"dropout", 0.2}, {"final_dropout", true}, {"positional_embeddings", nullptr}};
  Json vl = {{"num_layers", kVlBlocks}, {"num_attention_heads", 32}, {"attention_head_dim", w.context / 32},
             {"dropout", 0.2}, {"final_dropout", true}, {"positional_embeddings", nullptr}};
  Json head = {{"action_dim", 32}, {"action_horizon", 16}, {"add_pos_embed", true}, {"backbone_embedding_dim", w.context},
               {"hidden_size", w.out}, {"input_embedding_dim", w.hidden}, {"max_action_dim", 32}, {"max_state_dim", 64},
               {"model_dtype", "float32"}, {"num_target_vision_tokens", 32}, {"tune_diffusion_model", true},
               {"tune_projector", true}, {"use_vlln", true}, {"diffusion_model_cfg", dit}, {"vl_self_attention_cfg", vl}};
  Json config = {{"action_dim", 32}, {"action_horizon", 16}, {"architectures", {"GR00T_N1_5"}}, {"hidden_size", w.context},
                 {"model_dtype", "float32"}, {"model_type", "gr00t_n1_5"},
                 {"torch_dtype", dtype == Dtype::kBF16 ? "bfloat16" : "float32"}, {"action_head_cfg", head},
                 {"pwmerge_synthetic", true}};
  return config.dump(2) + "\n";
}

using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

std::vector<std::byte> f32_bytes(const RowMajor& m) {
  std::vector<std::byte> out(static_cast<std::size_t>(m.size()) * 4);
  for (Eigen::Index i = 0; i < m.size(); ++i) {
    const float v = static_cast<float>(m.data()[i]);
    std::memcpy(out.data() + 4 * i, &v, 4);
  }
  return out;
}


// Every module name of the synthetic policy (parents included, "" for the root), as PyTorch's
// named_modules() lists them: the parents of every tensor, plus the parameter-free modules
// diffusers puts beside the linear layers (attn1.to_out.1 and ff.net.1 / ff.net.3, dropouts).
std::vector<std::string> synth_module_names(const std::vector<SynthTensor>& tensors) {
  std::set<std::string> names = {""};
  auto add_with_parents = [&](std::string module) {
    for (;;) {
      names.insert(module);
      const auto dot = module.rfind('.');
      if (dot == std::string::npos) break;
      module.resize(dot);
    }
  };
  for (const auto& t : tensors) {
    add_with_parents(t.name.substr(0, t.name.rfind('.')));
    if (ends_with(t.name, "attn1.to_out.0.weight")) add_with_parents(t.name.substr(0, t.name.size() - 8) + "1");
    if (ends_with(t.name, "ff.net.2.weight")) {
      const std::string net = t.name.substr(0, t.name.size() - 9);
      add_with_parents(net + ".1");
      add_with_parents(net + ".3");
    }
  }
  return {names.begin(), names.end()};
}

// PEFT (0.14 and later) stores a target list of 20 or more names shortened to the fewest
// dotted suffixes that select every target and nothing else (tuners_utils.py,
// _find_minimal_target_modules): targets in sorted order, each taking its shortest suffix
// that no other module ends with, unless a suffix already taken covers it. PEFT saves the
// resulting set in hash order; the synthetic bank writes it sorted.
std::vector<std::string> peft_minimal_targets(const std::vector<std::string>& targets, const std::vector<std::string>& all_modules) {
  const std::set<std::string> target_set(targets.begin(), targets.end());
  auto suffixes = [](const std::string& name) {  // shortest first
    std::vector<std::string> out;
    for (std::size_t end = name.size();;) {
      const auto dot = name.rfind('.', end == 0 ? 0 : end - 1);
      out.push_back(dot == std::string::npos ? name : name.substr(dot + 1));
      if (dot == std::string::npos) break;
      end = dot;
    }
    return out;
  };
  std::set<std::string> other_suffixes;
  for (const auto& m : all_modules)
    if (!target_set.count(m))
      for (const auto& s : suffixes(m)) other_suffixes.insert(s);
  std::set<std::string> chosen;
  for (const auto& target : target_set) {
    const bool covered = std::any_of(chosen.begin(), chosen.end(), [&](const std::string& c) { return ends_with(target, "." + c) || target == c; });
    if (covered) continue;
    for (const auto& s : suffixes(target))
      if (!other_suffixes.count(s)) {
        chosen.insert(s);
        break;
      }
  }
  return {chosen.begin(), chosen.end()};
}

// adapter_config.json as PEFT 0.17 writes it: every LoraConfig field, keys sorted, indent 2,
// no trailing newline (config.py, PeftConfigMixin.save_pretrained).
std::string peft_adapter_config(const SynthOptions& options, const std::vector<std::string>& targets, const Json& modules_to_save) {
  const bool integral_alpha = options.alpha == std::floor(options.alpha) && options.alpha < 1e9;
  nlohmann::json c = {
      {"alpha_pattern", nlohmann::json::object()}, {"auto_mapping", nullptr}, {"base_model_name_or_path", "nvidia/GR00T-N1.5-3B"},
      {"bias", "none"}, {"corda_config", nullptr}, {"eva_config", nullptr}, {"exclude_modules", nullptr},
      {"fan_in_fan_out", false}, {"inference_mode", true}, {"init_lora_weights", true}, {"layer_replication", nullptr},
      {"layers_pattern", nullptr}, {"layers_to_transform", nullptr}, {"loftq_config", nlohmann::json::object()},
      {"lora_bias", false}, {"lora_dropout", 0.1}, {"megatron_config", nullptr}, {"megatron_core", "megatron.core"},
      {"peft_type", "LORA"}, {"qalora_group_size", 16}, {"r", options.rank}, {"rank_pattern", nlohmann::json::object()},
      {"revision", nullptr}, {"target_modules", targets}, {"target_parameters", nullptr}, {"task_type", "CAUSAL_LM"},
      {"trainable_token_indices", nullptr}, {"use_dora", false}, {"use_qalora", false}, {"use_rslora", false}};
  c["lora_alpha"] = integral_alpha ? nlohmann::json(static_cast<std::int64_t>(options.alpha)) : nlohmann::json(options.alpha);
  c["modules_to_save"] = modules_to_save.is_null() ? nlohmann::json(nullptr) : nlohmann::json::parse(modules_to_save.dump());
  return c.dump(2);
}

// The model card PeftModel.save_pretrained writes beside the adapter (huggingface_hub's
// template; its long body of empty sections is left out).
std::string peft_model_card() {
  return "---\nbase_model: nvidia/GR00T-N1.5-3B\nlibrary_name: peft\npipeline_tag: text-generation\ntags:\n"
         "- base_model:adapter:nvidia/GR00T-N1.5-3B\n- lora\n- transformers\n---\n\n# Model Card for Model ID\n\n"
         "### Framework versions\n\n- PEFT 0.17.1\n";
}

// trainer_state.json as transformers' Trainer writes it (json.dumps(indent=2, sort_keys=True) + "\n").
std::string trainer_state(std::size_t expert, std::uint64_t seed) {
  nlohmann::json log = nlohmann::json::array();
  Rng rng = rng_for(seed, "trainer_state", expert);
  for (std::uint64_t step = kLogSteps; step <= kFinalStep; step += kLogSteps) {
    const double progress = static_cast<double>(step) / static_cast<double>(kFinalStep);
    const double loss = std::round((0.08 + 0.9 * (1.0 - progress) * (1.0 - progress) + 0.01 * rng.uniform()) * 1e4) / 1e4;
    log.push_back({{"epoch", std::round(progress * 1e4) / 1e4}, {"grad_norm", std::round((0.5 + 0.2 * rng.uniform()) * 1e4) / 1e4},
                   {"learning_rate", 1e-4 * (1.0 - progress)}, {"loss", loss}, {"step", step}});
  }
  nlohmann::json state = {
      {"best_global_step", nullptr}, {"best_metric", nullptr}, {"best_model_checkpoint", nullptr}, {"epoch", 1.0},
      {"eval_steps", 500}, {"global_step", kFinalStep}, {"is_hyper_param_search", false}, {"is_local_process_zero", true},
      {"is_world_process_zero", true}, {"log_history", log}, {"logging_steps", kLogSteps}, {"max_steps", kFinalStep},
      {"num_input_tokens_seen", 0}, {"num_train_epochs", 1}, {"save_steps", kFinalStep}, {"stateful_callbacks", nlohmann::json::object()},
      {"total_flos", 0.0}, {"train_batch_size", 32}, {"trial_name", nullptr}, {"trial_params", nullptr}};
  return state.dump(2) + "\n";
}

// One expert's adapter files (adapter_config.json, adapter_model.safetensors, README.md).
void write_adapter_files(const std::string& dir, std::size_t expert, std::uint64_t divisor, const SynthOptions& options) {
  const auto tensors = gr00t_action_head_tensors(divisor);
  const auto modules = gr00t_adapted_modules(options.layout);
  const Eigen::MatrixXd basis = synth_task_basis(divisor, expert, options.seed);
  const auto r = static_cast<Eigen::Index>(options.rank);
  std::vector<TensorPlan> plans;
  std::vector<std::vector<std::byte>> data;
  for (const auto& module : modules) {
    const SynthTensor& base = *std::find_if(tensors.begin(), tensors.end(), [&](const SynthTensor& t) { return t.name == module + ".weight"; });
    const auto out = static_cast<Eigen::Index>(base.shape[0]), in = static_cast<Eigen::Index>(base.shape[1]);
    Rng rng = rng_for(options.seed, module, 1000 + expert);
    RowMajor a(r, in), b(out, r);
    const double a_scale = std::sqrt(3.0 / static_cast<double>(in));
    for (Eigen::Index i = 0; i < a.size(); ++i) a.data()[i] = a_scale * rng.uniform();
    if (is_cross_attention_kv(module)) {
      // Rows in the task subspace: coefficients of unit-norm-ish rows, plus 5% noise.
      RowMajor coeff(r, static_cast<Eigen::Index>(kTaskDims));
      for (Eigen::Index i = 0; i < coeff.size(); ++i) coeff.data()[i] = rng.uniform() * std::sqrt(3.0 / kTaskDims);
      a = coeff * basis.transpose() + 0.05 * a;
    }
    for (Eigen::Index i = 0; i < b.size(); ++i) b.data()[i] = 0.02 * rng.uniform();
    const std::string prefix = std::string(kPeftKeyPrefix) + module;
    plans.push_back({prefix + ".lora_A.weight", Dtype::kF32, {options.rank, static_cast<std::uint64_t>(in)}});
    data.push_back(f32_bytes(a));
    plans.push_back({prefix + ".lora_B.weight", Dtype::kF32, {static_cast<std::uint64_t>(out), options.rank}});
    data.push_back(f32_bytes(b));
  }
  Json modules_to_save = nullptr;
  if (options.interface == SynthInterface::kTaskSpecific) {
    // The paper's task-specific action-interface baseline: the action encoder and decoder are
    // trained with the task, so PEFT saves them whole (modules_to_save; its save drops the
    // "modules_to_save.<adapter>" part of the key, leaving the base tensor's own name).
    modules_to_save = Json::array({"action_encoder", "action_decoder"});
    for (const auto& t : tensors) {
      if (t.name.rfind("action_head.action_encoder.", 0) != 0 && t.name.rfind("action_head.action_decoder.", 0) != 0) continue;
      std::vector<float> values = base_values(t, options.seed);
      Rng rng = rng_for(options.seed, t.name, 2000 + expert);
      for (auto& v : values) v += static_cast<float>(0.01 * rng.uniform());
      plans.push_back({std::string(kPeftKeyPrefix) + t.name, Dtype::kF32, t.shape});
      data.push_back(std::vector<std::byte>(values.size() * 4));
      std::memcpy(data.back().data(), values.data(), data.back().size());
    }
  }
  const auto ordered = reference_order(plans);
  SafetensorsWriter writer((fs::path(dir) / kAdapterWeightsName).string(), ordered);
  for (const auto& p : ordered) {
    const auto it = std::find_if(plans.begin(), plans.end(), [&](const TensorPlan& x) { return x.name == p.name; });
    writer.write_tensor(p.name, data[static_cast<std::size_t>(it - plans.begin())]);
  }
  writer.finish();
  const auto targets = peft_minimal_targets(modules, synth_module_names(tensors));
  write_text_file((fs::path(dir) / kAdapterConfigName).string(), peft_adapter_config(options, targets, modules_to_save));
  write_text_file((fs::path(dir) / "README.md").string(), peft_model_card());
}

// One expert as Isaac-GR00T's fine-tuning leaves its output folder (gr00t/experiment/runner.py):
// experiment_cfg/metadata.json written when the run starts, copied into every checkpoint-<step>/
// by CheckpointFormatCallback; the adapter saved in each checkpoint and, at the end, at the root
// beside trainer_state.json. The trainer's pickles (optimizer.pt, scheduler.pt, rng_state.pth,
// training_args.bin) are not written: pwmerge never reads them.
void write_expert(const std::string& dir, std::size_t expert, std::uint64_t divisor, const SynthOptions& options,
                  const std::string& metadata) {
  const fs::path checkpoint = fs::path(dir) / ("checkpoint-" + std::to_string(kFinalStep));
  fs::create_directories(checkpoint / "experiment_cfg");
  fs::create_directories(fs::path(dir) / "experiment_cfg");
  const std::string state = trainer_state(expert, options.seed);
  for (const fs::path& folder : {checkpoint, fs::path(dir)}) {
    write_adapter_files(folder.string(), expert, divisor, options);
    write_text_file((folder / kGr00tMetadataPath).string(), metadata);
    write_text_file((folder / "trainer_state.json").string(), state);
  }
}

// Routing episodes drawn from the task structure (synth.h says what each token is).
void write_contexts(const std::string& path, std::uint64_t divisor, const SynthOptions& options) {
  const auto width = static_cast<Eigen::Index>(Widths(divisor).context);
  const std::uint64_t tokens = divisor == 1 ? 300 : 24;
  const std::uint64_t episodes = options.contexts;
  std::vector<Eigen::MatrixXd> bases;
  for (std::size_t t = 0; t < options.experts; ++t) bases.push_back(synth_task_basis(divisor, t, options.seed));
  const double sqrt3 = std::sqrt(3.0);  // uniform in [-sqrt3, sqrt3) has unit variance
  const double noise = 0.3 / std::sqrt(static_cast<double>(width));
  const auto in_subspace = [&](Rng& rng, const Eigen::MatrixXd& basis, Eigen::Index dims) {
    Eigen::VectorXd z(dims);
    for (Eigen::Index j = 0; j < dims; ++j) z(j) = sqrt3 * rng.uniform();
    return Eigen::VectorXd(basis.leftCols(dims) * z);
  };

  std::vector<float> values(static_cast<std::size_t>(episodes * tokens * static_cast<std::uint64_t>(width)));
  std::vector<std::uint8_t> mask(episodes * tokens, 0);
  std::vector<std::int64_t> labels(episodes);
  for (std::uint64_t e = 0; e < episodes; ++e) {
    const std::size_t task = e % options.experts;
    labels[e] = static_cast<std::int64_t>(task);
    Rng rng = rng_for(options.seed, "context-episode", e);
    const std::uint64_t valid = tokens / 2 + rng.below(tokens - tokens / 2 + 1);
    // The distractor is a sibling in the task's group half of the time: the two then share
    // objects and directions, and a distractor-heavy scene can mislead a router.
    const std::size_t group = task / kGroupSize * kGroupSize, group_size = std::min(kGroupSize, options.experts - group);
    std::size_t distractor = task;
    if (group_size > 1 && rng.below(2) == 0) distractor = group + (task - group + 1 + rng.below(group_size - 1)) % group_size;
    else if (options.experts > 1) distractor = (task + 1 + rng.below(options.experts - 1)) % options.experts;
    const double task_share = 0.35 + 0.3 * (rng.uniform() + 1.0) / 2.0;
    for (std::uint64_t p = 0; p < tokens; ++p) {
      // Token p's kind by its position among the valid tokens: task (35-65%), the group's
      // shared directions (20%), the distractor (the rest up to 90%), background (10%);
      // padding is loud content of another task.
      const double position = static_cast<double>(p) / static_cast<double>(valid);
      Eigen::VectorXd h = Eigen::VectorXd::Zero(width);
      double spread = noise;
      if (p >= valid) h = 25.0 * in_subspace(rng, bases[(task + 1) % options.experts], kTaskDims);
      else if (position < task_share) h = in_subspace(rng, bases[task], kTaskDims);
      else if (position < task_share + 0.2) h = in_subspace(rng, bases[task], kSharedDims);
      else if (position < 0.9) h = in_subspace(rng, bases[distractor], kTaskDims);
      else spread = std::sqrt(8.0 / static_cast<double>(width)) * sqrt3;  // as energetic as a task token
      for (Eigen::Index i = 0; i < width; ++i) h(i) += spread * rng.uniform();
      float* out = values.data() + (e * tokens + p) * static_cast<std::uint64_t>(width);
      for (Eigen::Index i = 0; i < width; ++i) out[i] = static_cast<float>(h(i));
      mask[e * tokens + p] = p < valid ? 1 : 0;
    }
  }
  const std::vector<TensorPlan> plans = reference_order({{"context", Dtype::kF32, {episodes, tokens, static_cast<std::uint64_t>(width)}},
                                                         {"labels", Dtype::kI64, {episodes}},
                                                         {"mask", Dtype::kU8, {episodes, tokens}}});
  SafetensorsWriter writer(path, plans);
  for (const auto& plan : plans) {
    if (plan.name == "context") writer.write_tensor(plan.name, std::as_bytes(std::span(values)));
    else if (plan.name == "labels") writer.write_tensor(plan.name, std::as_bytes(std::span(labels)));
    else writer.write_tensor(plan.name, std::as_bytes(std::span(mask)));
  }
  writer.finish();
}

}  // namespace

bool SynthOptions::is_valid(std::string* error) const {
  auto fail = [&](const std::string& text) {
    if (error) *error = text;
    return false;
  };
  if (profile != "gr00t-n1.5" && profile != "gr00t-n1.5-tiny")
    return fail("--profile = " + profile + ", violated constraint: gr00t-n1.5 or gr00t-n1.5-tiny");
  if (experts < 1 || experts > kMaxSynthExperts)
    return fail("--experts = " + std::to_string(experts) + ", violated constraint: 1 <= experts <= " + std::to_string(kMaxSynthExperts));
  const std::uint64_t narrowest = 1536 / profile_divisor(profile);
  if (rank < 1 || rank > narrowest)
    return fail("--rank = " + std::to_string(rank) + ", violated constraint: 1 <= rank <= " + std::to_string(narrowest));
  if (!std::isfinite(alpha) || alpha <= 0) return fail("--alpha = " + std::to_string(alpha) + ", violated constraint: alpha > 0");
  if (base_dtype != Dtype::kF32 && base_dtype != Dtype::kBF16)
    return fail("--base-dtype = " + std::string(dtype_name(base_dtype)) + ", violated constraint: f32 or bf16");
  if (contexts > 100000) return fail("--contexts = " + std::to_string(contexts) + ", violated constraint: contexts <= 100000");
  if (calib_tokens > 100000)
    return fail("--calib = " + std::to_string(calib_tokens) + ", violated constraint: at most 100000 tokens per expert and module");
  if (out_dir.empty()) return fail("--out = \"\", violated constraint: an output folder is required");
  return true;
}

std::uint64_t profile_divisor(const std::string& profile) {
  if (profile == "gr00t-n1.5") return 1;
  if (profile == "gr00t-n1.5-tiny") return 16;
  throw_error(ErrorCategory::kUsage, "", "unknown profile '" + profile + "' (expected gr00t-n1.5 or gr00t-n1.5-tiny)");
}

std::vector<SynthTensor> gr00t_action_head_tensors(std::uint64_t d) {
  const Widths w(d);
  std::vector<SynthTensor> t;
  auto linear = [&](const std::string& name, std::uint64_t out, std::uint64_t in, std::size_t shard) {
    t.push_back({name + ".weight", {out, in}, shard});
    t.push_back({name + ".bias", {out}, shard});
  };
  const std::string ts = "action_head.model.timestep_encoder.timestep_embedder.";
  linear(ts + "linear_1", w.hidden, w.timestep, 0);
  linear(ts + "linear_2", w.hidden, w.hidden, 0);
  for (std::size_t i = 0; i < kDitBlocks; ++i) {
    const std::string p = "action_head.model.transformer_blocks." + std::to_string(i) + ".";
    const std::size_t shard = i < kDitBlocks / 2 ? 0 : 1;
    const std::uint64_t kv_in = i % 2 == 0 ? w.context : w.hidden;  // even blocks cross-attend to VL tokens
    linear(p + "norm1.linear", 2 * w.hidden, w.hidden, shard);
    linear(p + "attn1.to_q", w.hidden, w.hidden, shard);
    linear(p + "attn1.to_k", w.hidden, kv_in, shard);
    linear(p + "attn1.to_v", w.hidden, kv_in, shard);
    linear(p + "attn1.to_out.0", w.hidden, w.hidden, shard);
    linear(p + "ff.net.0.proj", w.ff, w.hidden, shard);
    linear(p + "ff.net.2", w.hidden, w.ff, shard);
  }
  linear("action_head.model.proj_out_1", 2 * w.hidden, w.hidden, 1);
  linear("action_head.model.proj_out_2", w.out, w.hidden, 1);
  for (std::size_t j = 0; j < kVlBlocks; ++j) {
    const std::string p = "action_head.vl_self_attention.transformer_blocks." + std::to_string(j) + ".";
    t.push_back({p + "norm1.weight", {w.context}, 1});
    t.push_back({p + "norm1.bias", {w.context}, 1});
    linear(p + "attn1.to_q", w.context, w.context, 1);
    linear(p + "attn1.to_k", w.context, w.context, 1);
    linear(p + "attn1.to_v", w.context, w.context, 1);
    linear(p + "attn1.to_out.0", w.context, w.context, 1);
    t.push_back({p + "norm3.weight", {w.context}, 1});
    t.push_back({p + "norm3.bias", {w.context}, 1});
    linear(p + "ff.net.0.proj", w.vl_ff, w.context, 1);
    linear(p + "ff.net.2", w.context, w.vl_ff, 1);
  }
  t.push_back({"action_head.vlln.weight", {w.context}, 1});
  t.push_back({"action_head.vlln.bias", {w.context}, 1});
  // Shard 3: the category-specific action interface (stored [categories, in, out]) and embeddings.
  auto category = [&](const std::string& name, std::uint64_t in, std::uint64_t out) {
    t.push_back({name + ".W", {kCategories, in, out}, 2});
    t.push_back({name + ".b", {kCategories, out}, 2});
  };
  category("action_head.state_encoder.layer1", 64, w.out);
  category("action_head.state_encoder.layer2", w.out, w.hidden);
  category("action_head.action_encoder.W1", 32, w.hidden);
  category("action_head.action_encoder.W2", 2 * w.hidden, w.hidden);
  category("action_head.action_encoder.W3", w.hidden, w.hidden);
  category("action_head.action_decoder.layer1", w.out, w.out);
  category("action_head.action_decoder.layer2", w.out, 32);
  t.push_back({"action_head.future_tokens.weight", {32, w.hidden}, 2});
  t.push_back({"action_head.position_embedding.weight", {w.positions, w.hidden}, 2});
  return t;
}

std::vector<std::string> gr00t_adapted_modules(SynthLayout layout) {
  std::vector<std::string> projections = {"attn1.to_q", "attn1.to_k", "attn1.to_v"};
  if (layout == SynthLayout::kAllLinear)
    projections.insert(projections.end(), {"attn1.to_out.0", "ff.net.0.proj", "ff.net.2"});
  std::vector<std::string> out;
  for (std::size_t i = 0; i < kDitBlocks; ++i)
    for (const auto& p : projections) out.push_back("action_head.model.transformer_blocks." + std::to_string(i) + "." + p);
  for (std::size_t j = 0; j < kVlBlocks; ++j)
    for (const auto& p : projections) out.push_back("action_head.vl_self_attention.transformer_blocks." + std::to_string(j) + "." + p);
  return out;
}

Eigen::MatrixXd synth_task_basis(std::uint64_t divisor, std::size_t expert, std::uint64_t seed) {
  const auto width = static_cast<Eigen::Index>(Widths(divisor).context);
  Eigen::MatrixXd raw(width, static_cast<Eigen::Index>(kTaskDims));
  Rng shared = rng_for(seed, "task-group", expert / kGroupSize);
  Rng own = rng_for(seed, "task-own", expert);
  for (Eigen::Index i = 0; i < width; ++i)
    for (Eigen::Index j = 0; j < static_cast<Eigen::Index>(kTaskDims); ++j)
      raw(i, j) = j < static_cast<Eigen::Index>(kSharedDims) ? shared.uniform() : own.uniform();
  Eigen::HouseholderQR<Eigen::MatrixXd> qr(raw);
  return qr.householderQ() * Eigen::MatrixXd::Identity(width, static_cast<Eigen::Index>(kTaskDims));
}

SynthReport synthesize(const SynthOptions& options) {
  std::string error;
  if (!options.is_valid(&error)) throw_error(ErrorCategory::kUsage, "", error);
  const std::uint64_t divisor = profile_divisor(options.profile);
  StagedDirectory stage(options.out_dir, options.force);
  SynthReport report;
  const std::string base_dir = stage.path_for("base/config.json");
  fs::path base = fs::path(base_dir).parent_path();
  write_text_file(base_dir, config_json(divisor, options.base_dtype));
  write_base_shards(base.string(), divisor, options, report);
  write_text_file(stage.path_for(std::string("base/") + std::string(kGr00tMetadataPath)), detail::synth_base_metadata(options.seed));
  // A shared interface: every expert post-trained under one normalization, computed from the
  // union of all tasks' data. Task-specific: each expert's own task only.
  std::vector<std::size_t> all_tasks(options.experts);
  for (std::size_t t = 0; t < options.experts; ++t) all_tasks[t] = t;
  const std::string shared_metadata = detail::synth_expert_metadata(options.seed, all_tasks);
  for (std::size_t e = 0; e < options.experts; ++e) {
    const std::string name = detail::synth_expert_name(e, options.experts);
    const std::string dir = fs::path(stage.path_for(std::string("experts/") + name + "/x")).parent_path().string();
    write_expert(dir, e, divisor, options,
                 options.interface == SynthInterface::kShared ? shared_metadata : detail::synth_expert_metadata(options.seed, {e}));
    report.expert_dirs.push_back((fs::path(options.out_dir) / "experts" / name).string());
  }
  report.base_dir = (fs::path(options.out_dir) / "base").string();
  report.adapted_modules = gr00t_adapted_modules(options.layout).size();
  if (options.contexts > 0) {
    write_contexts(stage.path_for(std::string(kSynthContextsName)), divisor, options);
    report.contexts_file = (fs::path(options.out_dir) / kSynthContextsName).string();
  }
  if (options.calib_tokens > 0) {
    detail::write_synth_calibration(stage.path_for("calib.safetensors"), divisor, options);
    report.calib_file = (fs::path(options.out_dir) / "calib.safetensors").string();
  }
  stage.commit();
  return report;
}

}  // namespace pwmerge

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
      const double scale = base_scale(t);
      const bool layer_norm_weight = t.name.find("norm") != std::string::npos && ends_with(t.name, ".weight") && t.shape.size() == 1;
      Rng rng = rng_for(options.seed, t.name, 0);
      const std::uint64_t n = checked_numel(t.shape, t.name);
      std::vector<std::byte> bytes(static_cast<std::size_t>(n) * bytes_per);
      for (std::uint64_t i = 0; i < n; ++i) {
        const float v = static_cast<float>((layer_norm_weight ? 1.0 : 0.0) + scale * rng.uniform());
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

std::string metadata_json(std::uint64_t seed) {
  Rng rng = rng_for(seed, "experiment_cfg/metadata.json", 0);
  auto stats = [&](std::size_t dims) {
    Json s = Json::object();
    std::vector<double> mx, mn, mean, sd, q01, q99;
    for (std::size_t i = 0; i < dims; ++i) {
      const double centre = 0.5 * rng.uniform(), spread = 0.5 + 0.25 * (rng.uniform() + 1.0);
      // Rounded to 1e-6 so the numbers print the same everywhere.
      auto r6 = [](double v) { return std::round(v * 1e6) / 1e6; };
      mx.push_back(r6(centre + spread));
      mn.push_back(r6(centre - spread));
      mean.push_back(r6(centre));
      sd.push_back(r6(spread / 2));
      q01.push_back(r6(centre - 0.95 * spread));
      q99.push_back(r6(centre + 0.95 * spread));
    }
    return Json{{"max", mx}, {"min", mn}, {"mean", mean}, {"std", sd}, {"q01", q01}, {"q99", q99}};
  };
  Json modality = {{"absolute", true}, {"rotation_type", nullptr}, {"continuous", true}};
  Json arm = modality, gripper = modality;
  arm["shape"] = {7};
  gripper["shape"] = {1};
  Json entry = {
      {"statistics", {{"state", {{"single_arm", stats(7)}, {"gripper", stats(1)}}}, {"action", {{"single_arm", stats(7)}, {"gripper", stats(1)}}}}},
      {"modalities", {{"video", {{"ego_view", {{"resolution", {256, 256}}, {"channels", 3}, {"fps", 20.0}}}}},
                      {"state", {{"single_arm", arm}, {"gripper", gripper}}},
                      {"action", {{"single_arm", arm}, {"gripper", gripper}}}}},
      {"embodiment_tag", "new_embodiment"}};
  return Json{{"new_embodiment", entry}}.dump(4);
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


void write_expert(const std::string& dir, std::size_t expert, std::uint64_t divisor, const SynthOptions& options,
                  const std::string& metadata) {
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
  const auto ordered = reference_order(plans);
  SafetensorsWriter writer((fs::path(dir) / kAdapterWeightsName).string(), ordered);
  for (const auto& p : ordered) {
    const auto it = std::find_if(plans.begin(), plans.end(), [&](const TensorPlan& x) { return x.name == p.name; });
    writer.write_tensor(p.name, data[static_cast<std::size_t>(it - plans.begin())]);
  }
  writer.finish();

  Json config = {{"alpha_pattern", Json::object()}, {"auto_mapping", nullptr}, {"base_model_name_or_path", "nvidia/GR00T-N1.5-3B"},
                 {"bias", "none"}, {"fan_in_fan_out", false}, {"inference_mode", true}, {"init_lora_weights", true},
                 {"layers_pattern", nullptr}, {"layers_to_transform", nullptr}, {"lora_alpha", options.alpha},
                 {"lora_dropout", 0.1}, {"modules_to_save", nullptr}, {"peft_type", "LORA"}, {"r", options.rank},
                 {"rank_pattern", Json::object()}, {"revision", nullptr}, {"target_modules", modules},
                 {"task_type", "CAUSAL_LM"}, {"use_dora", false}, {"use_rslora", false}};
  write_text_file((fs::path(dir) / kAdapterConfigName).string(), config.dump(2) + "\n");
  fs::create_directories(fs::path(dir) / "experiment_cfg");
  write_text_file((fs::path(dir) / kGr00tMetadataPath).string(), metadata);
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
  if (experts < 1 || experts > 99) return fail("--experts = " + std::to_string(experts) + ", violated constraint: 1 <= experts <= 99");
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
  const std::string metadata = metadata_json(options.seed);
  write_text_file(stage.path_for(std::string("base/") + std::string(kGr00tMetadataPath)), metadata);
  for (std::size_t e = 0; e < options.experts; ++e) {
    const std::string name = detail::synth_expert_name(e);
    const std::string dir = fs::path(stage.path_for(std::string("experts/") + name + "/x")).parent_path().string();
    write_expert(dir, e, divisor, options, metadata);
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

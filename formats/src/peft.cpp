#include <pwmerge/formats/peft.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/mapped_file.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <map>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

[[noreturn]] void config_error(const std::string& source, const std::string& field, const std::string& detail) {
  throw_error(ErrorCategory::kConfig, source, "field '" + abbreviated(field) + "' " + detail);
}

// PEFT's layer rule: re.match(r".*\.L\.(\d+)\.", key) per layers_pattern entry L.
Pattern compile_layer_pattern(const std::string& layers_pattern, const std::string& source, const std::string& field) {
  return Pattern::compile(".*\\.(?:" + layers_pattern + ")\\.(\\d+)\\.", source, field);
}

ModuleSelector parse_selector(const Json& value, const std::string& source, const std::string& field) {
  ModuleSelector sel;
  if (value.is_null()) return sel;
  if (value.is_string()) {
    const std::string& s = value.get_ref<const std::string&>();
    if (s == "all-linear") {
      sel.kind = ModuleSelector::Kind::kAllLinear;
      return sel;
    }
    sel.compiled = Pattern::compile(s, source, field);
    sel.kind = ModuleSelector::Kind::kRegex;
    sel.regex = s;
    return sel;
  }
  if (value.is_array()) {
    sel.kind = ModuleSelector::Kind::kList;
    for (const auto& v : value) {
      sel.names.push_back(json_string(v, source, field + "[]"));
      sel.name_index.add_name(sel.names.back());
    }
    return sel;
  }
  config_error(source, field, "must be a list of module names, a regex string or null, got " + value.dump());
}

std::optional<std::int64_t> layer_index(std::string_view module, const std::vector<Pattern>& matchers) {
  // Without layers_pattern: the first numbered segment after any other segment.
  static const Pattern any_layer = Pattern::compile(R"(.*\.[^.]*\.(\d+)\.)", "(built in)", "layers_pattern");
  auto try_pattern = [&](const Pattern& p) -> std::optional<std::int64_t> {
    const auto digits = p.prefix_capture(module);  // PEFT uses re.match: anchored at the start only
    if (!digits) return std::nullopt;
    // A digit run too long for int64 is not a layer index PEFT could have written.
    std::int64_t index = 0;
    const auto r = std::from_chars(digits->data(), digits->data() + digits->size(), index);
    if (r.ec != std::errc()) return std::nullopt;
    return index;
  };
  if (matchers.empty()) return try_pattern(any_layer);
  for (const auto& p : matchers)
    if (auto idx = try_pattern(p)) return idx;
  return std::nullopt;
}

bool get_bool(const Json& config, const char* key, const std::string& source) {
  const auto it = config.find(key);
  if (it == config.end() || it->is_null()) return false;
  if (!it->is_boolean()) config_error(source, key, "must be true or false, got " + it->dump());
  return it->get<bool>();
}

}  // namespace

bool ModuleSelector::matches(std::string_view module) const {
  switch (kind) {
    case Kind::kNone: return false;
    case Kind::kAllLinear: return true;
    case Kind::kRegex: return compiled && compiled->full_match(module);
    case Kind::kList: return name_index.first_match(module).has_value();
  }
  return false;
}

bool AdapterConfig::targets(std::string_view module) const {
  if (exclude_modules.matches(module)) return false;
  if (!target_modules.matches(module)) return false;
  // As PEFT: layer indexes filter only suffix matches of a list (a key listed exactly is always
  // targeted), and an empty list of layers means all layers.
  if (layers_to_transform && !layers_to_transform->empty() && target_modules.kind == ModuleSelector::Kind::kList &&
      !target_modules.name_index.has_name(module)) {
    const auto idx = layer_index(module, layer_matchers);
    if (!idx) return false;
    return std::binary_search(layers_to_transform->begin(), layers_to_transform->end(), *idx);
  }
  return true;
}

std::uint64_t AdapterConfig::rank_for(std::string_view module) const {
  const auto i = rank_keys.first_match(module);
  return i ? rank_pattern[*i].second : r;
}

double AdapterConfig::alpha_for(std::string_view module) const {
  const auto i = alpha_keys.first_match(module);
  return i ? alpha_pattern[*i].second : lora_alpha;
}

double AdapterConfig::scale_for(std::string_view module) const {
  const double rank = static_cast<double>(rank_for(module));
  const double alpha = alpha_for(module);
  return use_rslora ? alpha / std::sqrt(rank) : alpha / rank;
}

bool AdapterConfig::saves_module_of(std::string_view tensor_name) const {
  const auto dot = tensor_name.rfind('.');
  const std::string_view module = dot == std::string_view::npos ? tensor_name : tensor_name.substr(0, dot);
  return saved_index.first_match(module).has_value();
}

namespace {
AdapterConfig parse_adapter_config_fields(const Json& config, const std::string& source) {
  if (!config.is_object()) throw_error(ErrorCategory::kConfig, source, "adapter config must be a JSON object");
  AdapterConfig c;
  c.source = source;
  if (auto it = config.find("peft_type"); it != config.end() && !it->is_null()) {
    c.peft_type = json_string(*it, source, "peft_type");
    if (c.peft_type != "LORA")
      config_error(source, "peft_type", "is '" + c.peft_type + "'; pwmerge merges LORA adapters only");
  }
  if (auto it = config.find("r"); it != config.end()) {
    c.r = json_uint(*it, source, "r");
    if (c.r == 0) config_error(source, "r", "must be at least 1");
  }
  if (auto it = config.find("lora_alpha"); it != config.end()) {
    c.lora_alpha = json_number(*it, source, "lora_alpha");
    if (!std::isfinite(c.lora_alpha)) config_error(source, "lora_alpha", "must be finite");
  }
  c.use_rslora = get_bool(config, "use_rslora", source);
  c.use_dora = get_bool(config, "use_dora", source);
  c.fan_in_fan_out = get_bool(config, "fan_in_fan_out", source);
  c.lora_bias = get_bool(config, "lora_bias", source);
  if (auto it = config.find("bias"); it != config.end() && !it->is_null()) {
    const std::string& b = json_string(*it, source, "bias");
    if (b == "none") c.bias = LoraBias::kNone;
    else if (b == "all") c.bias = LoraBias::kAll;
    else if (b == "lora_only") c.bias = LoraBias::kLoraOnly;
    else config_error(source, "bias", "must be \"none\", \"all\" or \"lora_only\", got \"" + b + "\"");
  }
  if (auto it = config.find("target_modules"); it != config.end())
    c.target_modules = parse_selector(*it, source, "target_modules");
  if (auto it = config.find("exclude_modules"); it != config.end())
    c.exclude_modules = parse_selector(*it, source, "exclude_modules");
  if (auto it = config.find("layers_to_transform"); it != config.end() && !it->is_null()) {
    std::vector<std::int64_t> layers;
    if (it->is_number_integer()) layers.push_back(it->get<std::int64_t>());
    else if (it->is_array())
      for (const auto& v : *it) {
        if (!v.is_number_integer()) config_error(source, "layers_to_transform", "must hold integers, got " + v.dump());
        layers.push_back(v.get<std::int64_t>());
      }
    else config_error(source, "layers_to_transform", "must be an integer or a list of integers, got " + it->dump());
    std::sort(layers.begin(), layers.end());  // only membership matters (PEFT tests `in`)
    c.layers_to_transform = std::move(layers);
  }
  if (auto it = config.find("layers_pattern"); it != config.end() && !it->is_null()) {
    if (it->is_string()) {
      // PEFT treats an empty string like no pattern (the default layer regex).
      if (!it->get_ref<const std::string&>().empty()) {
        c.layer_matchers.push_back(compile_layer_pattern(it->get<std::string>(), source, "layers_pattern"));
        c.layers_pattern.push_back(it->get<std::string>());
      }
    } else if (it->is_array()) {
      for (const auto& v : *it) {
        const std::string& p = json_string(v, source, "layers_pattern[]");
        c.layer_matchers.push_back(compile_layer_pattern(p, source, "layers_pattern[]"));
        c.layers_pattern.push_back(p);
      }
    } else {
      config_error(source, "layers_pattern", "must be a string or a list of strings, got " + it->dump());
    }
  }
  if (auto it = config.find("rank_pattern"); it != config.end() && !it->is_null()) {
    if (!it->is_object()) config_error(source, "rank_pattern", "must be an object of pattern -> rank");
    for (const auto& [k, v] : it->items()) {
      c.rank_keys.add_pattern(k, source, "rank_pattern." + k);
      const std::uint64_t rank = json_uint(v, source, "rank_pattern." + k);
      if (rank == 0) config_error(source, "rank_pattern." + k, "must be at least 1");
      c.rank_pattern.emplace_back(k, rank);
    }
  }
  if (auto it = config.find("alpha_pattern"); it != config.end() && !it->is_null()) {
    if (!it->is_object()) config_error(source, "alpha_pattern", "must be an object of pattern -> alpha");
    for (const auto& [k, v] : it->items()) {
      c.alpha_keys.add_pattern(k, source, "alpha_pattern." + k);
      const double alpha = json_number(v, source, "alpha_pattern." + k);
      if (!std::isfinite(alpha)) config_error(source, "alpha_pattern." + k, "must be finite");
      c.alpha_pattern.emplace_back(k, alpha);
    }
  }
  if (auto it = config.find("modules_to_save"); it != config.end() && !it->is_null()) {
    if (!it->is_array()) config_error(source, "modules_to_save", "must be a list of module names, got " + it->dump());
    for (const auto& v : *it) {
      c.modules_to_save.push_back(json_string(v, source, "modules_to_save[]"));
      c.saved_index.add_name(c.modules_to_save.back());
    }
  }
  if (auto it = config.find("init_lora_weights"); it != config.end() && !it->is_null())
    c.init_lora_weights = it->is_boolean() ? (it->get<bool>() ? "true" : "false") : json_string(*it, source, "init_lora_weights");
  if (auto it = config.find("task_type"); it != config.end() && it->is_string()) c.task_type = it->get<std::string>();
  if (auto it = config.find("base_model_name_or_path"); it != config.end() && it->is_string())
    c.base_model_name_or_path = it->get<std::string>();
  return c;
}
}  // namespace

AdapterConfig parse_adapter_config(const Json& config, const std::string& source) {
  // The json_* accessors report a wrongly typed value as kFormat; in adapter_config.json it is
  // an invalid configuration field, which the contract reports as kConfig (same message).
  try {
    return parse_adapter_config_fields(config, source);
  } catch (const Error& e) {
    if (e.category() != ErrorCategory::kFormat) throw;
    throw Error(ErrorCategory::kConfig, e.path(), e.tensor(), e.offset(), e.detail());
  }
}

AdapterConfig read_adapter_config(const std::string& path) { return parse_adapter_config(read_ordered_json_file(path), path); }

PeftAdapter::PeftAdapter(std::string folder, AdapterConfig config, SafetensorsFile weights)
    : folder_(std::move(folder)), config_(std::move(config)), weights_(std::move(weights)) {}

std::string default_expert_name(const std::string& folder) {
  fs::path p = fs::path(folder).lexically_normal();
  if (!p.has_filename() && p.has_parent_path()) p = p.parent_path();
  std::string name = p.filename().string();
  if (name == "." || name == "..") name = fs::absolute(p).lexically_normal().filename().string();
  const std::string_view step = std::string_view(name).substr(std::min<std::size_t>(name.size(), 11));
  const bool checkpoint = name.rfind("checkpoint-", 0) == 0 && !step.empty() &&
                          std::all_of(step.begin(), step.end(), [](char c) { return c >= '0' && c <= '9'; });
  if (checkpoint) {
    const std::string run = fs::absolute(p).lexically_normal().parent_path().filename().string();
    if (!run.empty()) name = run + "-" + name;
  }
  return name;
}

bool is_safe_expert_name(std::string_view name) {
  if (name.empty() || name.size() > 128) return false;
  auto alnum = [](char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9'); };
  if (!alnum(name.front())) return false;
  return std::all_of(name.begin(), name.end(), [&](char c) { return alnum(c) || c == '.' || c == '_' || c == '-'; });
}

PeftAdapter PeftAdapter::open(const std::string& folder, std::string name) {
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) throw_error(ErrorCategory::kIo, folder, "is not an adapter folder");
  const std::string config_path = (fs::path(folder) / kAdapterConfigName).string();
  const std::string weights_path = (fs::path(folder) / kAdapterWeightsName).string();
  if (!fs::exists(config_path, ec)) throw_error(ErrorCategory::kFormat, folder, "has no " + std::string(kAdapterConfigName));
  if (!fs::exists(weights_path, ec)) {
    if (fs::exists(fs::path(folder) / "adapter_model.bin", ec))
      throw_error(ErrorCategory::kUnsupported, folder, "holds adapter_model.bin (pickle); pwmerge reads adapter_model.safetensors only");
    throw_error(ErrorCategory::kFormat, folder, "has no " + std::string(kAdapterWeightsName));
  }
  PeftAdapter adapter(folder, read_adapter_config(config_path), SafetensorsFile::open(weights_path));
  adapter.name_ = name.empty() ? default_expert_name(folder) : std::move(name);
  if (!is_safe_expert_name(adapter.name_))
    throw_error(ErrorCategory::kUsage, folder,
                "expert name '" + adapter.name_ + "' is not safe in file and tensor names (a letter or digit, then letters, digits, "
                "'.', '_' or '-'); name it with --expert NAME=DIR");

  const AdapterConfig& cfg = adapter.config_;
  auto problem = [&](const std::string& tensor, const std::string& message) {
    adapter.unsupported_.push_back({tensor, message});
  };
  if (cfg.use_dora) problem("", "use_dora is true: DoRA rescales whole rows and is not a low-rank update");
  if (cfg.lora_bias) problem("", "lora_bias is true: lora_B carries a bias, which pwmerge cannot merge yet");
  for (const char* init : {"pissa", "olora", "corda", "loftq"})
    if (cfg.init_lora_weights.rfind(init, 0) == 0)
      problem("", "init_lora_weights is \"" + cfg.init_lora_weights + "\": that initialisation changes the base weights, so B@A alone is not the update");

  std::map<std::string, LoraModule> modules;
  const std::string& path = adapter.weights_.path();
  for (const TensorInfo& t : adapter.weights_.tensors()) {
    std::string key = t.name;
    if (key.rfind(kPeftKeyPrefix, 0) == 0) key = key.substr(kPeftKeyPrefix.size());
    std::vector<std::string> parts;
    for (std::size_t start = 0;;) {
      const auto dot = key.find('.', start);
      parts.push_back(key.substr(start, dot == std::string::npos ? std::string::npos : dot - start));
      if (dot == std::string::npos) break;
      start = dot + 1;
    }
    std::size_t role_at = parts.size();
    for (std::size_t i = 0; i < parts.size(); ++i)
      if (parts[i].rfind("lora_", 0) == 0) {
        role_at = i;
        break;
      }
    if (role_at == parts.size()) {
      adapter.saved_.push_back({key, &t});
      continue;
    }
    std::string module;
    for (std::size_t i = 0; i < role_at; ++i) module += (i ? "." : "") + parts[i];
    // A sanity bound on names (real ones are < 200 bytes); matching itself is linear.
    if (module.size() > limits::kMaxModuleNameBytes)
      throw Error(ErrorCategory::kFormat, path, t.name.substr(0, 80) + "...", Error::kNoOffset,
                  "module name of " + std::to_string(module.size()) + " bytes exceeds the limit of " +
                      std::to_string(limits::kMaxModuleNameBytes));
    const std::string& role = parts[role_at];
    std::vector<std::string> rest(parts.begin() + static_cast<std::ptrdiff_t>(role_at) + 1, parts.end());
    std::string leaf = rest.empty() ? "" : rest.back();
    if (rest.size() == 2) {
      if (adapter.adapter_name_.empty()) adapter.adapter_name_ = rest[0];
      else if (adapter.adapter_name_ != rest[0])
        throw Error(ErrorCategory::kFormat, path, t.name, Error::kNoOffset,
                    "holds adapter '" + rest[0] + "' beside '" + adapter.adapter_name_ + "'; one adapter per folder expected");
    } else if (rest.size() > 2) {
      throw Error(ErrorCategory::kFormat, path, t.name, Error::kNoOffset, "is not a recognised PEFT LoRA key");
    }
    if (module.empty()) throw Error(ErrorCategory::kFormat, path, t.name, Error::kNoOffset, "LoRA key names no module");
    if (role == "lora_magnitude_vector") {
      problem(t.name, "DoRA magnitude vector: DoRA is not a low-rank update");
      continue;
    }
    if (role == "lora_embedding_A" || role == "lora_embedding_B") {
      problem(t.name, "embedding LoRA (" + role + ") is not supported yet");
      continue;
    }
    if (role != "lora_A" && role != "lora_B")
      throw Error(ErrorCategory::kFormat, path, t.name, Error::kNoOffset, "has an unknown LoRA role '" + role + "'");
    if (role == "lora_B" && leaf == "bias") {
      problem(t.name, "lora_B bias (lora_bias) is not supported yet");
      continue;
    }
    if (leaf != "weight") throw Error(ErrorCategory::kFormat, path, t.name, Error::kNoOffset, "is not a recognised PEFT LoRA key");
    LoraModule& m = modules[module];
    m.module = module;
    const TensorInfo*& slot = role == "lora_A" ? m.a : m.b;
    if (slot) throw Error(ErrorCategory::kFormat, path, t.name, Error::kNoOffset, "repeats " + role + " of module " + module);
    slot = &t;
  }

  for (auto& [module_name, m] : modules) {
    const TensorInfo* any = m.a ? m.a : m.b;
    if (!m.a || !m.b)
      throw Error(ErrorCategory::kFormat, path, any->name, Error::kNoOffset,
                  std::string("has no matching ") + (m.a ? "lora_B" : "lora_A") + " for module " + module_name);
    for (const TensorInfo* t : {m.a, m.b})
      if (!is_floating(t->dtype))
        throw Error(ErrorCategory::kDtype, path, t->name, Error::kNoOffset,
                    "has dtype " + std::string(dtype_name(t->dtype)) + "; LoRA factors must be F32, F16, BF16 or F64");
    if (m.a->shape.size() == 4 || m.b->shape.size() == 4) {
      problem(m.a->name, "convolution LoRA (4-D factors) is not supported yet");
      continue;
    }
    if (m.a->shape.size() != 2 || m.b->shape.size() != 2)
      throw Error(ErrorCategory::kShape, path, m.a->name, Error::kNoOffset,
                  "LoRA factors must be 2-D, got lora_A " + shape_to_string(m.a->shape) + " and lora_B " + shape_to_string(m.b->shape));
    if (m.a->shape[0] != m.b->shape[1])
      throw Error(ErrorCategory::kShape, path, m.b->name, Error::kNoOffset,
                  "lora_B " + shape_to_string(m.b->shape) + " does not match the rank of lora_A " + shape_to_string(m.a->shape));
    if (m.a->shape[0] == 0) throw Error(ErrorCategory::kShape, path, m.a->name, Error::kNoOffset, "has rank 0");
    const std::uint64_t expected = cfg.rank_for(module_name);
    if (m.rank() != expected)
      throw Error(ErrorCategory::kConfig, path, m.a->name, Error::kNoOffset,
                  "has rank " + std::to_string(m.rank()) + " but " + std::string(kAdapterConfigName) + " gives module " + module_name +
                      " rank " + std::to_string(expected) + " (r / rank_pattern)");
    if (module_name.find(".base_layer") != std::string::npos || module_name.find(".modules_to_save") != std::string::npos ||
        module_name.find(".original_module") != std::string::npos) {
      problem(m.a->name, "LoRA nested inside a PEFT wrapper (base_layer / modules_to_save / original_module); its place in the base model is ambiguous");
      continue;
    }
    if (!cfg.targets(module_name))
      problem(m.a->name, "module " + module_name + " carries LoRA factors but target_modules / exclude_modules / layers_to_transform do not select it");
    adapter.modules_.push_back(m);
  }
  // bias = "all" / "lora_only" matters only through the bias tensors it saved: a file without
  // them holds a plain LoRA (the trained biases were not kept).
  for (const auto& s : adapter.saved_) {
    const bool trained_bias = cfg.bias != LoraBias::kNone && s.name.size() > 5 && s.name.compare(s.name.size() - 5, 5, ".bias") == 0;
    problem(s.tensor->name,
            cfg.saves_module_of(s.name) ? "modules_to_save replaces the full tensor " + s.name + "; merging full replacements is not supported yet"
            : trained_bias              ? "trained bias " + s.name + " (bias is not \"none\") is a full tensor; merging it is not supported yet"
                                        : "full tensor " + s.name + " saved beside the LoRA factors; merging it is not supported yet");
  }
  return adapter;
}

void PeftAdapter::require_mergeable() const {
  if (unsupported_.empty()) return;
  const auto& p = unsupported_.front();
  throw Error(ErrorCategory::kUnsupported, folder_, p.tensor, Error::kNoOffset, p.message);
}

const LoraModule* PeftAdapter::find(std::string_view module) const {
  const auto it = std::lower_bound(modules_.begin(), modules_.end(), module,
                                   [](const LoraModule& m, std::string_view key) { return m.module < key; });
  return it != modules_.end() && it->module == module ? &*it : nullptr;
}

}  // namespace pwmerge

namespace pwmerge {

Json scale_one_adapter_config(std::vector<std::pair<std::string, std::int64_t>> module_ranks, bool fan_in_fan_out, const AdapterConfig& like) {
  PWM_ASSERT(!module_ranks.empty());
  std::map<std::int64_t, std::size_t> rank_votes;
  for (const auto& [name, rank] : module_ranks) rank_votes[rank] += 1;
  const std::int64_t r =
      std::max_element(rank_votes.begin(), rank_votes.end(), [](const auto& a, const auto& b) { return a.second < b.second; })->first;
  // Patterns as sorted maps: PEFT writes the config with sort_keys=True, and a sorted map
  // inserts in O(log n) where an ordered one searches linearly.
  InputJson rank_pattern = InputJson::object();
  Json targets = Json::array();
  std::sort(module_ranks.begin(), module_ranks.end());
  for (const auto& [name, rank] : module_ranks) {
    targets.push_back(name);
    if (rank != r) {
      std::string escaped;
      for (char c : name) escaped += (c == '.' ? std::string("\\.") : std::string(1, c));
      rank_pattern[escaped] = rank;
    }
  }
  const Json alpha_pattern(rank_pattern);  // scale 1 everywhere: alpha = r per module too
  return {{"alpha_pattern", alpha_pattern}, {"base_model_name_or_path", like.base_model_name_or_path},
          {"bias", "none"}, {"fan_in_fan_out", fan_in_fan_out}, {"inference_mode", true}, {"init_lora_weights", true},
          {"layers_pattern", nullptr}, {"layers_to_transform", nullptr}, {"lora_alpha", r}, {"lora_bias", false},
          {"lora_dropout", 0.0}, {"modules_to_save", nullptr}, {"peft_type", "LORA"}, {"r", r},
          {"rank_pattern", rank_pattern}, {"target_modules", targets},
          {"task_type", like.task_type.empty() ? Json(nullptr) : Json(like.task_type)}, {"use_dora", false},
          {"use_rslora", false}};
}

}  // namespace pwmerge

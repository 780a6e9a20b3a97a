// pwmerge inspect — what a checkpoint, an adapter or a safetensors file holds.
#include "commands.h"
#include "common.h"

#include <pwmerge/compiler.h>
#include <pwmerge/bank.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/interface.h>
#include <pwmerge/manifest.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>

namespace pwmerge::cli {
namespace fs = std::filesystem;
namespace {

Json describe_tensors(const std::vector<const SafetensorsFile*>& files, const InterfaceProfile& profile, bool list_all) {
  std::map<std::string, std::uint64_t> dtype_counts;
  std::uint64_t bytes = 0, count = 0;
  Json tensors = Json::array(), frozen = Json::array();
  for (const auto* f : files)
    for (const auto& t : f->tensors()) {
      dtype_counts[std::string(dtype_name(t.dtype))] += 1;
      bytes += t.byte_size();
      count += 1;
      if (profile.is_frozen_tensor(t.name)) frozen.push_back(t.name);
      if (list_all) tensors.push_back({{"name", t.name}, {"dtype", dtype_name(t.dtype)}, {"shape", t.shape}});
    }
  Json out = {{"tensor_count", count}, {"data_bytes", bytes}, {"dtypes", dtype_counts}, {"frozen_tensors", frozen}};
  if (list_all) out["tensors"] = tensors;
  return out;
}

// The embodiment tags of a folder's experiment_cfg/metadata.json (empty without one).
Json embodiment_tags(const std::string& folder) {
  std::error_code ec;
  const fs::path meta = fs::path(folder) / kGr00tMetadataPath;
  return fs::exists(meta, ec) ? Json(read_gr00t_metadata(meta.string()).embodiment_tags) : Json::array();
}

// A trainer's run folder keeps its saved checkpoints beside the final adapter.
Json checkpoint_folders(const std::string& folder) {
  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(folder))
    if (entry.is_directory() && entry.path().filename().string().rfind("checkpoint-", 0) == 0 &&
        fs::exists(entry.path() / kAdapterConfigName))
      names.push_back(entry.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

bool holds_expert_subfolder(const std::string& folder) {
  for (const auto& entry : fs::directory_iterator(folder))
    if (entry.is_directory() && fs::exists(entry.path() / kAdapterConfigName)) return true;
  return false;
}

Json inspect_bank(const std::string& path, const std::string& interface) {
  std::vector<PeftAdapter> adapters;
  for (const auto& e : list_expert_folders(path)) adapters.push_back(e.open());
  std::vector<const PeftAdapter*> ptrs;
  for (const auto& a : adapters) ptrs.push_back(&a);
  const InterfaceProfile profile = resolve_profile(interface, nullptr, ptrs);
  Json experts = Json::array();
  for (const auto& a : adapters)
    experts.push_back({{"name", a.name()}, {"path", a.folder()}, {"modules", a.modules().size()}, {"r", a.config().r},
                       {"embodiment_tags", embodiment_tags(a.folder())}, {"checkpoints", checkpoint_folders(a.folder())}});
  Json shared = {{"profile", profile.name}, {"shared", true}};
  try {
    check_experts(profile, nullptr, ptrs);
  } catch (const Error& e) {
    shared["shared"] = false;
    shared["problem"] = e.what();
  }
  return {{"kind", "bank"}, {"path", path}, {"experts", experts}, {"interface", shared}};
}

Json inspect_adapter(const std::string& path, const std::string& interface, bool list_all) {
  const PeftAdapter adapter = PeftAdapter::open(path);
  const AdapterConfig& c = adapter.config();
  const InterfaceProfile profile = resolve_profile(interface, nullptr, {&adapter});
  Json modules = Json::array();
  std::map<std::uint64_t, std::uint64_t> ranks;
  Json touching = Json::array();
  for (const auto& m : adapter.modules()) {
    ranks[m.rank()] += 1;
    if (profile.is_frozen_tensor(m.module + ".weight")) touching.push_back(m.module);
    modules.push_back({{"module", m.module}, {"rank", m.rank()}, {"scale", c.scale_for(m.module)},
                       {"in", m.a->shape[1]}, {"out", m.b->shape[0]}, {"dtype", dtype_name(m.a->dtype)}});
  }
  Json rank_hist = Json::object();
  for (const auto& [r, n] : ranks) rank_hist[std::to_string(r)] = n;
  Json problems = Json::array();
  for (const auto& p : adapter.unsupported()) problems.push_back({{"tensor", p.tensor}, {"reason", p.message}});
  Json saved = Json::array();
  for (const auto& s : adapter.saved_tensors()) saved.push_back(s.name);
  return {{"kind", "adapter"}, {"path", path}, {"name", adapter.name()}, {"r", c.r}, {"lora_alpha", c.lora_alpha},
          {"use_rslora", c.use_rslora}, {"fan_in_fan_out", c.fan_in_fan_out}, {"module_count", adapter.modules().size()},
          {"ranks", rank_hist}, {"modules", modules}, {"saved_tensors", saved}, {"mergeable", problems.empty()},
          {"unsupported", problems}, {"tensors", describe_tensors({&adapter.weights()}, profile, list_all)},
          {"interface", {{"profile", profile.name}, {"modules_on_frozen_tensors", touching}}},
          {"embodiment_tags", embodiment_tags(path)}, {"checkpoints", checkpoint_folders(path)}};
}

Json inspect_checkpoint(const std::string& path, const std::string& interface, bool list_all) {
  const Checkpoint ckpt = Checkpoint::open(path);
  const InterfaceProfile profile = resolve_profile(interface, &path, {});
  std::vector<const SafetensorsFile*> files;
  for (const auto& s : ckpt.shards()) files.push_back(&s);
  Json out = {{"kind", "checkpoint"}, {"path", path}, {"sharded", ckpt.sharded()}, {"shards", ckpt.shard_names()},
              {"tensors", describe_tensors(files, profile, list_all)}, {"interface", {{"profile", profile.name}}},
              {"embodiment_tags", embodiment_tags(path)}};
  std::error_code ec;
  if (fs::exists(fs::path(path) / kManifestName, ec)) {
    // A manifest that cannot be read is reported, not fatal: the checkpoint itself was read.
    try {
      const Manifest m = read_manifest(path);
      Json sources = Json::object();
      for (const auto& f : m.interface.frozen_files) sources[f.name] = frozen_file_source_name(f.source);
      out["merged_by_pwmerge"] = {{"merge", m.merge}, {"interface_verified", m.interface.verified}, {"frozen_file_sources", sources}};
    } catch (const Error& e) {
      out["merged_by_pwmerge"] = {{"manifest_error", e.what()}};
    }
  }
  return out;
}

std::string tags_text(const Json& tags) {
  if (tags.empty()) return "none (no experiment_cfg/metadata.json)";
  std::string text;
  for (const auto& t : tags) text += (text.empty() ? "" : ", ") + t.get<std::string>();
  return text;
}

void print_human(const Json& j) {
  std::printf("%s: %s\n", j["kind"].get<std::string>().c_str(), j["path"].get<std::string>().c_str());
  if (j["kind"] == "bank") {
    for (const auto& e : j["experts"])
      std::printf("  expert %s: %zu modules, r %llu, embodiment tags %s%s\n", e["name"].get<std::string>().c_str(),
                  e["modules"].get<std::size_t>(), static_cast<unsigned long long>(e["r"].get<std::uint64_t>()),
                  tags_text(e["embodiment_tags"]).c_str(), e["checkpoints"].empty() ? "" : (", checkpoints " + e["checkpoints"].dump()).c_str());
    const Json& i = j["interface"];
    std::printf("  action interface (%s): %s\n", i["profile"].get<std::string>().c_str(),
                i["shared"].get<bool>() ? "shared by every expert" : ("NOT shared: " + i["problem"].get<std::string>()).c_str());
    return;
  }
  std::printf("  embodiment tags: %s\n", tags_text(j["embodiment_tags"]).c_str());
  const Json& t = j["tensors"];
  std::printf("  tensors: %llu (%llu data bytes), dtypes %s\n", static_cast<unsigned long long>(t["tensor_count"].get<std::uint64_t>()),
              static_cast<unsigned long long>(t["data_bytes"].get<std::uint64_t>()), t["dtypes"].dump().c_str());
  if (j["kind"] == "adapter") {
    std::printf("  adapted modules: %zu, ranks %s, r %llu, lora_alpha %g%s%s\n", j["module_count"].get<std::size_t>(),
                j["ranks"].dump().c_str(), static_cast<unsigned long long>(j["r"].get<std::uint64_t>()), j["lora_alpha"].get<double>(),
                j["use_rslora"].get<bool>() ? ", rsLoRA" : "", j["fan_in_fan_out"].get<bool>() ? ", fan_in_fan_out" : "");
    if (!j["modules"].empty())
      std::printf("  scale of %s: %g\n", j["modules"][0]["module"].get<std::string>().c_str(), j["modules"][0]["scale"].get<double>());
    for (const auto& p : j["unsupported"]) std::printf("  not mergeable: %s %s\n", p["tensor"].get<std::string>().c_str(), p["reason"].get<std::string>().c_str());
    const auto& touching = j["interface"]["modules_on_frozen_tensors"];
    std::printf("  frozen interface (%s): %s\n", j["interface"]["profile"].get<std::string>().c_str(),
                touching.empty() ? "untouched" : ("LoRA on " + std::to_string(touching.size()) + " frozen tensors").c_str());
  } else {
    std::printf("  shards: %s\n", j["shards"].dump().c_str());
    std::printf("  frozen interface (%s): %zu frozen tensors present\n", j["interface"]["profile"].get<std::string>().c_str(),
                t["frozen_tensors"].size());
    if (j.contains("merged_by_pwmerge")) {
      const Json& m = j["merged_by_pwmerge"];
      if (m.contains("manifest_error")) {
        std::printf("  %s cannot be read: %s\n", std::string(kManifestName).c_str(), m["manifest_error"].get<std::string>().c_str());
        return;
      }
      std::printf("  merged by pwmerge: %s, interface verified: %s\n", m["merge"].dump().c_str(),
                  m["interface_verified"].get<bool>() ? "yes" : "NO");
      for (const auto& [file, source] : m["frozen_file_sources"].items())
        std::printf("  %s: the %s\n", file.c_str(), source == "experts" ? "experts' shared file" : "base's file");
    }
  }
}

}  // namespace

Json inspect_command(const std::string& path, const std::string& interface, bool list_tensors) {
  std::error_code ec;
  const bool folder = fs::is_directory(path, ec);
  const auto holds = [&](std::string_view name) { return fs::exists(fs::path(path) / name, ec); };
  if (folder && holds(kAdapterConfigName)) return inspect_adapter(path, interface, list_tensors);
  if (folder && !holds(kIndexFileName) && !holds(kSingleShardName) && holds_expert_subfolder(path)) return inspect_bank(path, interface);
  if (folder) return inspect_checkpoint(path, interface, list_tensors);
  const SafetensorsFile file = SafetensorsFile::open(path);
  const InterfaceProfile profile = interface == "auto" ? InterfaceProfile{} : resolve_profile(interface, nullptr, {});
  return {{"kind", "safetensors"}, {"path", path}, {"metadata", file.metadata()}, {"tensors", describe_tensors({&file}, profile, list_tensors)}};
}

Command add_inspect(CLI::App& app) {
  auto* cmd = app.add_subcommand("inspect", "Show what a checkpoint, a PEFT adapter (or run) folder or a folder of experts holds");
  auto path = std::make_shared<std::string>();
  auto json = std::make_shared<bool>(false);
  auto all = std::make_shared<bool>(false);
  auto interface = std::make_shared<std::string>("auto");
  cmd->add_option("PATH", *path, "Checkpoint folder, adapter or run folder, folder of experts, or .safetensors file")->required();
  cmd->add_option("--interface", *interface, "Frozen action interface: auto, none, gr00t-n1.5 or a profile JSON file")->capture_default_str();
  cmd->add_flag("--json", *json, "Print JSON on stdout");
  cmd->add_flag("--tensors", *all, "List every tensor");
  return {cmd, [=] {
            const Json out = inspect_command(*path, *interface, *all);
            if (*json || out["kind"] == "safetensors") std::printf("%s\n", out.dump(2).c_str());
            else print_human(out);
            return kExitOk;
          }};
}

}  // namespace pwmerge::cli

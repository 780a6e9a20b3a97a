#include "model_card.h"

#include <pwmerge/formats/peft.h>
#include <pwmerge/methods.h>
#include <pwmerge/operators.h>

namespace pwmerge::detail {
namespace {

// A YAML scalar that reads back as exactly `text` (double-quoted, escapes for " and \).
std::string yaml_string(const std::string& text) {
  std::string out = "\"";
  for (const char c : text) out += c == '"' || c == '\\' ? std::string("\\") + c : std::string(1, c);
  return out + "\"";
}

std::string value_text(const Json& v) {
  if (v.is_string()) return v.get<std::string>();
  if (v.is_number_float()) return number_text(v.get<double>());
  return v.dump();
}

}  // namespace

std::string model_card(const Manifest& m, const std::string& base_model) {
  const std::string method = m.merge.value("method", std::string("?"));
  const MethodInfo* info = find_merge_method(method);
  const bool adapter = m.format == OutputFormat::kAdapter;
  std::string card = "---\n";
  if (!base_model.empty()) card += "base_model: " + yaml_string(base_model) + "\n";
  card += std::string("library_name: ") + (adapter ? "peft" : "transformers") + "\n";
  card += "tags:\n- merge\n- lora\n- pwmerge\n- " + yaml_string(method) + "\n---\n\n";
  card += "# " + std::string(adapter ? "Merged LoRA adapter" : "Merged checkpoint") + " (" + method + ")\n\n";
  card += "Made by pwmerge " + m.tool_version + " from " + std::to_string(m.experts.size()) + " LoRA experts" +
          (base_model.empty() ? "" : " on `" + base_model + "`") + ".\n\n";
  card += "## Merge\n\n| parameter | value |\n|---|---|\n| method | " + method + " |\n";
  for (const auto& [key, value] : m.merge.items())
    if (key != "method" && key != "experts" && !value.is_null()) card += "| " + key + " | " + value_text(value) + " |\n";
  card += "| format | " + std::string(output_format_name(m.format)) + " |\n| dtype | " + output_dtype_name(m.dtype) + " |\n";
  if (m.out_rank) card += "| out_rank | " + std::to_string(*m.out_rank) + " |\n";
  card += "\n## Experts\n\n| expert | sha256 of " + std::string(kAdapterWeightsName) + " |\n|---|---|\n";
  for (const auto& e : m.experts) {
    std::string digest = "(not read)";
    for (const auto& f : e.files)
      if (f.path == kAdapterWeightsName) digest = f.sha256;
    card += "| " + e.name + " | `" + digest + "` |\n";
  }
  if (info && !info->reference.empty()) card += "\n## Method\n\n" + info->summary + ".\n\nReference: " + info->reference + "\n";
  const InterfaceRecord& i = m.interface;
  card += "\n## Frozen action interface\n\n";
  if (i.profile.empty()) {
    card += "No interface profile was enforced (`--interface none`, or no GR00T metadata found).\n";
  } else {
    card += "Profile `" + i.profile.name + "`, checks " + (i.checks_enforced ? "enforced" : "DISABLED (--allow-interface-changes)") + ": " +
            std::to_string(i.frozen_tensors.size()) + " frozen tensors and " + std::to_string(i.frozen_files.size()) + " frozen files, " +
            (i.verified ? "verified identical to their sources." : "NOT verified.") + "\n";
    for (const auto& p : i.problems) card += "- problem: " + p + "\n";
    for (const auto& f : i.frozen_files) card += "- `" + f.name + "` from the " + frozen_file_source_name(f.source) + " (sha256 `" + f.sha256 + "`)\n";
  }
  card += "\n## Reproduce\n\n`pwmerge.json` beside this card records every input's sha256 and this output's recipe point:\n\n"
          "```sh\npwmerge run pwmerge.json        # merges it again and compares every file\n"
          "pwmerge verify --base BASE .     # hashes and the frozen interface\n```\n";
  return card;
}

}  // namespace pwmerge::detail

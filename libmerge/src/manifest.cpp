#include <pwmerge/manifest.h>

#include <pwmerge/error.h>

#include <filesystem>

namespace pwmerge {
namespace {

// Reads fields of one manifest, naming the dotted path of each in its refusals.
class ManifestReader {
 public:
  explicit ManifestReader(const std::string& source) : source_(source) {}

  [[noreturn]] void fail(const std::string& field, const std::string& expected) const {
    throw_error(ErrorCategory::kFormat, source_, "field '" + field + "' " + expected);
  }
  const InputJson& object(const InputJson& v, const std::string& field) const {
    if (!v.is_object()) fail(field, "must be an object, got " + v.dump());
    return v;
  }
  const InputJson& array(const InputJson& v, const std::string& field) const {
    if (!v.is_array()) fail(field, "must be a list, got " + v.dump());
    return v;
  }
  const InputJson& at(const InputJson& parent, const std::string& parent_field, const char* key) const {
    const auto it = object(parent, parent_field).find(key);
    if (it == parent.end()) fail(join(parent_field, key), "is missing");
    return *it;
  }
  const InputJson* optional(const InputJson& parent, const std::string& parent_field, const char* key) const {
    const auto it = object(parent, parent_field).find(key);
    return it == parent.end() ? nullptr : &*it;
  }
  std::string string(const InputJson& parent, const std::string& parent_field, const char* key) const {
    return json_string(at(parent, parent_field, key), source_, join(parent_field, key));
  }
  std::uint64_t uint(const InputJson& parent, const std::string& parent_field, const char* key) const {
    return json_uint(at(parent, parent_field, key), source_, join(parent_field, key));
  }
  bool boolean(const InputJson& parent, const std::string& parent_field, const char* key) const {
    const InputJson& v = at(parent, parent_field, key);
    if (!v.is_boolean()) fail(join(parent_field, key), "must be true or false, got " + v.dump());
    return v.get<bool>();
  }
  std::vector<std::string> strings(const InputJson& v, const std::string& field) const {
    std::vector<std::string> out;
    for (const auto& s : array(v, field)) out.push_back(json_string(s, source_, field + "[]"));
    return out;
  }
  std::vector<FileRecord> files(const InputJson& v, const std::string& field) const {
    std::vector<FileRecord> out;
    for (const auto& f : array(v, field)) {
      const std::string item = field + "[]";
      out.push_back({string(f, item, "path"), uint(f, item, "bytes"), string(f, item, "sha256")});
    }
    return out;
  }
  static std::string join(const std::string& parent, const char* key) { return parent.empty() ? key : parent + "." + key; }
  const std::string& source() const { return source_; }

 private:
  const std::string& source_;
};

Json files_json(const std::vector<FileRecord>& files) {
  Json list = Json::array();
  for (const auto& f : files) list.push_back({{"path", f.path}, {"bytes", f.bytes}, {"sha256", f.sha256}});
  return list;
}

Json interface_json(const InterfaceRecord& r) {
  Json proof = {{"profile", r.profile.to_json()}, {"checks", r.checks_enforced ? "enforced" : "disabled"}};
  if (!r.profile.empty()) {
    Json tensors = Json::array(), files = Json::array();
    for (const auto& d : r.frozen_tensors) tensors.push_back(d.to_json());
    for (const auto& f : r.frozen_files) files.push_back({{"name", f.name}, {"sha256", f.sha256}, {"source", frozen_file_source_name(f.source)}});
    proof["frozen_tensors"] = tensors;
    proof["frozen_files"] = files;
  }
  proof["verified"] = r.verified;
  if (!r.problems.empty()) proof["problems"] = r.problems;
  return proof;
}

InterfaceRecord interface_from(const ManifestReader& in, const InputJson& v) {
  const std::string field = "interface";
  InterfaceRecord r;
  const InputJson& profile = in.at(v, field, "profile");
  r.profile = in.string(profile, "interface.profile", "name") == "none" ? InterfaceProfile{} : parse_profile(profile, in.source());
  const std::string checks = in.string(v, field, "checks");
  if (checks != "enforced" && checks != "disabled") in.fail("interface.checks", "must be \"enforced\" or \"disabled\", got \"" + checks + "\"");
  r.checks_enforced = checks == "enforced";
  r.verified = in.boolean(v, field, "verified");
  if (const InputJson* tensors = in.optional(v, field, "frozen_tensors"))
    for (const auto& d : in.array(*tensors, "interface.frozen_tensors"))
      r.frozen_tensors.push_back({in.string(d, "interface.frozen_tensors[]", "name"), in.string(d, "interface.frozen_tensors[]", "sha256")});
  if (const InputJson* files = in.optional(v, field, "frozen_files"))
    for (const auto& f : in.array(*files, "interface.frozen_files")) {
      const std::string item = "interface.frozen_files[]";
      FrozenFileRecord record{in.string(f, item, "name"), in.string(f, item, "sha256"), FrozenFileSource::kBase};
      if (in.optional(f, item, "source")) {
        const std::string source = in.string(f, item, "source");
        if (source == frozen_file_source_name(FrozenFileSource::kExperts)) record.source = FrozenFileSource::kExperts;
        else if (source != frozen_file_source_name(FrozenFileSource::kBase))
          in.fail(item + ".source", "must be \"experts\" or \"base\", got \"" + source + "\"");
      }
      r.frozen_files.push_back(std::move(record));
    }
  if (const InputJson* problems = in.optional(v, field, "problems")) r.problems = in.strings(*problems, "interface.problems");
  return r;
}

}  // namespace

std::optional<OutputFormat> parse_output_format(const std::string& name) {
  if (name == "checkpoint") return OutputFormat::kCheckpoint;
  if (name == "adapter") return OutputFormat::kAdapter;
  return std::nullopt;
}

const char* output_format_name(OutputFormat format) { return format == OutputFormat::kCheckpoint ? "checkpoint" : "adapter"; }

std::optional<OutputDtype> parse_output_dtype(const std::string& name) {
  if (name == "base") return OutputDtype::kBase;
  if (name == "f32") return OutputDtype::kF32;
  if (name == "bf16") return OutputDtype::kBF16;
  if (name == "f16") return OutputDtype::kF16;
  return std::nullopt;
}

const char* output_dtype_name(OutputDtype dtype) {
  switch (dtype) {
    case OutputDtype::kBase: return "base";
    case OutputDtype::kF32: return "f32";
    case OutputDtype::kBF16: return "bf16";
    case OutputDtype::kF16: return "f16";
  }
  return "?";
}

double Manifest::lambda() const {
  const auto it = merge.find("lambda");
  PWM_ASSERT(it != merge.end() && it->is_number());
  return it->get<double>();
}

Json Manifest::to_json() const {
  Json inputs = Json::object();
  if (base_files) inputs["base"] = {{"files", files_json(*base_files)}};
  Json experts_json = Json::array();
  for (const auto& e : experts) experts_json.push_back({{"name", e.name}, {"files", files_json(e.files)}});
  inputs["experts"] = experts_json;
  if (!digests_from_cache.empty()) inputs["digests_from_cache"] = digests_from_cache;
  Json modules_json = Json::array();
  for (const auto& m : modules) {
    Json entry = {{"module", m.module}, {"rank", m.rank}};
    if (out_rank) entry["dropped_energy_fraction"] = m.dropped_energy_fraction;
    if (!m.diagnostics.empty()) entry["diagnostics"] = m.diagnostics;
    modules_json.push_back(entry);
  }
  Json out = {{"tool", {{"name", "pwmerge"}, {"version", tool_version}, {"commit", tool_commit}}},
              {"format", output_format_name(format)},
              {"dtype", output_dtype_name(dtype)},
              {"merge", merge},
              {"interface", interface_json(interface)},
              {"inputs", inputs},
              {"outputs", files_json(outputs)},
              {"modules", modules_json}};
  if (out_rank) out["out_rank"] = *out_rank;
  if (!recipe.is_null()) out["recipe"] = recipe;
  return out;
}

Manifest Manifest::from_json(const InputJson& document, const std::string& source) {
  const ManifestReader in(source);
  Manifest m;
  const InputJson& tool = in.at(document, "", "tool");
  m.tool_version = in.string(tool, "tool", "version");
  m.tool_commit = in.string(tool, "tool", "commit");
  const auto format = parse_output_format(in.string(document, "", "format"));
  if (!format) in.fail("format", "must be \"checkpoint\" or \"adapter\"");
  m.format = *format;
  const auto dtype = parse_output_dtype(in.string(document, "", "dtype"));
  if (!dtype) in.fail("dtype", "must be base, f32, bf16 or f16");
  m.dtype = *dtype;
  m.merge = Json(in.object(in.at(document, "", "merge"), "merge"));
  m.merge.erase("lambda");  // kept last, where the compiler writes it
  m.merge["lambda"] = json_number(in.at(document["merge"], "merge", "lambda"), source, "merge.lambda");
  m.interface = interface_from(in, in.at(document, "", "interface"));
  const InputJson& inputs = in.at(document, "", "inputs");
  if (const InputJson* base = in.optional(inputs, "inputs", "base")) m.base_files = in.files(in.at(*base, "inputs.base", "files"), "inputs.base.files");
  for (const auto& e : in.array(in.at(inputs, "inputs", "experts"), "inputs.experts"))
    m.experts.push_back({in.string(e, "inputs.experts[]", "name"), in.files(in.at(e, "inputs.experts[]", "files"), "inputs.experts[].files")});
  if (const InputJson* cached = in.optional(inputs, "inputs", "digests_from_cache"))
    m.digests_from_cache = in.strings(*cached, "inputs.digests_from_cache");
  m.outputs = in.files(in.at(document, "", "outputs"), "outputs");
  if (const InputJson* rank = in.optional(document, "", "out_rank")) m.out_rank = static_cast<std::int64_t>(json_uint(*rank, source, "out_rank"));
  if (const InputJson* recipe = in.optional(document, "", "recipe")) m.recipe = Json(in.object(*recipe, "recipe"));
  for (const auto& e : in.array(in.at(document, "", "modules"), "modules")) {
    ModuleReport r;
    r.module = in.string(e, "modules[]", "module");
    r.rank = static_cast<std::int64_t>(in.uint(e, "modules[]", "rank"));
    if (const InputJson* dropped = in.optional(e, "modules[]", "dropped_energy_fraction"))
      r.dropped_energy_fraction = json_number(*dropped, source, "modules[].dropped_energy_fraction");
    if (const InputJson* diagnostics = in.optional(e, "modules[]", "diagnostics")) r.diagnostics = Json(in.object(*diagnostics, "modules[].diagnostics"));
    m.modules.push_back(std::move(r));
  }
  return m;
}

Manifest read_manifest(const std::string& folder) {
  const std::string path = (std::filesystem::path(folder) / kManifestName).string();
  return Manifest::from_json(read_json_file(path), path);
}

}  // namespace pwmerge

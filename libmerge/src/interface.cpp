#include <pwmerge/interface.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/mapped_file.h>
#include <pwmerge/formats/sha256.h>
#include <pwmerge/formats/limits.h>

#include <algorithm>
#include <filesystem>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {
constexpr std::uint64_t kChunkBytes = 4 << 20;  // streaming frozen tensors without mapping them
}  // namespace

bool glob_match(std::string_view pattern, std::string_view text) {
  // Iterative wildcard matching with single-star backtracking: linear in practice.
  std::size_t p = 0, t = 0, star = std::string_view::npos, mark = 0;
  while (t < text.size()) {
    if (p < pattern.size() && (pattern[p] == '?' || pattern[p] == text[t])) {
      ++p;
      ++t;
    } else if (p < pattern.size() && pattern[p] == '*') {
      star = p++;
      mark = t;
    } else if (star != std::string_view::npos) {
      p = star + 1;
      t = ++mark;
    } else {
      return false;
    }
  }
  while (p < pattern.size() && pattern[p] == '*') ++p;
  return p == pattern.size();
}

bool InterfaceProfile::is_frozen_tensor(std::string_view tensor_name) const {
  for (const auto& g : frozen_tensors)
    if (glob_match(g, tensor_name)) return true;
  return false;
}

Json InterfaceProfile::to_json() const {
  return Json{{"name", name}, {"frozen_tensors", frozen_tensors}, {"frozen_files", frozen_files}};
}

InterfaceProfile builtin_gr00t_n15_profile() {
  InterfaceProfile p;
  p.name = "gr00t-n1.5";
  p.frozen_tensors = {"action_head.action_encoder.*", "action_head.action_decoder.*", "action_head.state_encoder.*"};
  p.frozen_files = {std::string(kGr00tMetadataPath)};
  return p;
}

InterfaceProfile parse_profile(const InputJson& document, const std::string& source) {
  if (!document.is_object()) throw_error(ErrorCategory::kConfig, source, "interface profile must be a JSON object");
  InterfaceProfile p;
  const auto name = document.find("name");
  if (name == document.end()) throw_error(ErrorCategory::kConfig, source, "interface profile needs a 'name'");
  p.name = json_string(*name, source, "name");
  for (const char* field : {"frozen_tensors", "frozen_files"}) {
    const auto it = document.find(field);
    if (it == document.end()) continue;
    if (!it->is_array()) throw_error(ErrorCategory::kConfig, source, std::string("field '") + field + "' must be a list of strings");
    const bool files = std::string_view(field) == "frozen_files";
    auto& list = files ? p.frozen_files : p.frozen_tensors;
    for (const auto& v : *it) {
      const std::string& s = json_string(v, source, std::string(field) + "[]");
      if (s.empty()) throw_error(ErrorCategory::kConfig, source, std::string("field '") + field + "' holds an empty entry");
      if (files && (s.front() == '/' || s.find("..") != std::string::npos))
        throw_error(ErrorCategory::kConfig, source, "frozen file '" + s + "' must be a relative path inside the checkpoint");
      list.push_back(s);
    }
  }
  if (p.empty()) throw_error(ErrorCategory::kConfig, source, "interface profile freezes nothing; use --interface none instead");
  return p;
}

bool is_builtin_profile_spec(std::string_view spec) { return spec == "auto" || spec == "none" || spec == "gr00t-n1.5"; }

InterfaceProfile resolve_profile(const std::string& spec, const std::string* base_folder,
                                 const std::vector<const PeftAdapter*>& experts) {
  if (spec == "none") return {};
  if (spec == "gr00t-n1.5") return builtin_gr00t_n15_profile();
  if (spec == "auto") {
    std::error_code ec;
    bool gr00t = base_folder && fs::exists(fs::path(*base_folder) / kGr00tMetadataPath, ec);
    for (const auto* e : experts) gr00t = gr00t || fs::exists(fs::path(e->folder()) / kGr00tMetadataPath, ec);
    return gr00t ? builtin_gr00t_n15_profile() : InterfaceProfile{};
  }
  return parse_profile(read_json_file(spec), spec);
}

namespace {

// Where two copies of a frozen file differ ("" when they are the same by value). JSON files
// are compared as values, so a re-indented or re-ordered copy of the same statistics passes.
std::string file_difference(const std::string& file, const fs::path& a, const fs::path& b) {
  const std::string bytes_a = read_small_file(a.string(), limits::kMaxJsonFileBytes);
  const std::string bytes_b = read_small_file(b.string(), limits::kMaxJsonFileBytes);
  if (bytes_a == bytes_b) return "";
  if (fs::path(file).extension() != ".json") return "(bytes)";
  if (file == kGr00tMetadataPath) {  // small and ordered: the first difference in file order
    const Json ja = parse_ordered_json_strict(bytes_a, a.string()), jb = parse_ordered_json_strict(bytes_b, b.string());
    parse_gr00t_metadata(ja, a.string());
    parse_gr00t_metadata(jb, b.string());
    return first_metadata_difference(ja, jb);
  }
  return first_metadata_difference(parse_json_strict(bytes_a, a.string()), parse_json_strict(bytes_b, b.string()));
}

}  // namespace

std::vector<FrozenFileAgreement> compare_frozen_files(const InterfaceProfile& profile, const std::vector<const PeftAdapter*>& experts) {
  std::vector<FrozenFileAgreement> out;
  for (const auto& file : profile.frozen_files) {
    FrozenFileAgreement agreement;
    agreement.file = file;
    std::error_code ec;
    for (std::size_t i = 0; i < experts.size(); ++i) {
      if (fs::exists(fs::path(experts[i]->folder()) / file, ec)) agreement.carriers.push_back(i);
      else if (!agreement.missing) agreement.missing = i;
    }
    if (agreement.carriers.empty()) agreement.missing.reset();  // nobody carries it: the base's applies
    for (std::size_t k = 1; k < agreement.carriers.size() && !agreement.differing; ++k) {
      const std::size_t first = agreement.carriers.front(), other = agreement.carriers[k];
      const std::string where = file_difference(file, fs::path(experts[first]->folder()) / file, fs::path(experts[other]->folder()) / file);
      if (!where.empty()) {
        agreement.differing = other;
        agreement.difference = where;
      }
    }
    out.push_back(std::move(agreement));
  }
  return out;
}

void check_experts(const InterfaceProfile& profile, const Checkpoint* base, const std::vector<const PeftAdapter*>& experts) {
  if (profile.empty()) return;
  for (const auto* e : experts) {
    for (const auto& m : e->modules()) {
      const std::string weight = m.module + ".weight";
      if (profile.is_frozen_tensor(weight) || profile.is_frozen_tensor(m.module))
        throw Error(ErrorCategory::kInterface, e->folder(), weight, Error::kNoOffset,
                    "expert '" + e->name() + "' puts a LoRA on a tensor of the frozen action interface (" + profile.name + ")");
    }
    for (const auto& s : e->saved_tensors())
      if (profile.is_frozen_tensor(s.name))
        throw Error(ErrorCategory::kInterface, e->folder(), s.name, Error::kNoOffset,
                    "expert '" + e->name() + "' saves a replacement (modules_to_save) of a frozen action-interface tensor (" + profile.name + ")");
    if (base && !e->config().modules_to_save.empty())
      for (const auto& shard : base->shards())
        for (const auto& t : shard.tensors())
          if (profile.is_frozen_tensor(t.name) && e->config().saves_module_of(t.name))
            throw Error(ErrorCategory::kInterface, e->folder(), t.name, Error::kNoOffset,
                        "expert '" + e->name() + "' lists modules_to_save covering a frozen action-interface tensor (" + profile.name + ")");
  }
  for (const auto& agreement : compare_frozen_files(profile, experts)) {
    if (agreement.missing) {
      const PeftAdapter& lacking = *experts[*agreement.missing];
      throw_error(ErrorCategory::kInterface, lacking.folder(),
                  "expert '" + lacking.name() + "' has no " + agreement.file + " but expert '" + experts[agreement.carriers.front()]->name() +
                      "' does; the frozen action interface (" + profile.name + ") needs one shared file for every expert");
    }
    if (agreement.differing) {
      const PeftAdapter& first = *experts[agreement.carriers.front()];
      const PeftAdapter& other = *experts[*agreement.differing];
      const std::string where = agreement.difference.front() == '(' ? " " + agreement.difference : " at " + agreement.difference;
      throw_error(ErrorCategory::kInterface, (fs::path(other.folder()) / agreement.file).string(),
                  "expert '" + other.name() + "' differs from expert '" + first.name() + "' in " + agreement.file + where +
                      "; merged experts must share one normalization (the frozen action interface, " + profile.name + ")");
    }
  }
}

const char* frozen_file_source_name(FrozenFileSource source) { return source == FrozenFileSource::kExperts ? "experts" : "base"; }

std::vector<FrozenFileChoice> choose_frozen_files(const InterfaceProfile& profile, const std::string* base_folder,
                                                  const std::vector<const PeftAdapter*>& experts) {
  std::vector<FrozenFileChoice> out;
  for (const auto& file : profile.frozen_files) {
    std::error_code ec;
    const auto carrier = std::find_if(experts.begin(), experts.end(),
                                      [&](const PeftAdapter* e) { return fs::exists(fs::path(e->folder()) / file, ec); });
    if (carrier != experts.end())
      out.push_back({file, FrozenFileSource::kExperts, (fs::path((*carrier)->folder()) / file).string()});
    else if (base_folder && fs::exists(fs::path(*base_folder) / file, ec))
      out.push_back({file, FrozenFileSource::kBase, (fs::path(*base_folder) / file).string()});
  }
  return out;
}

Json FrozenDigest::to_json() const { return Json{{"name", name}, {"sha256", sha256}}; }

std::vector<FrozenDigest> frozen_tensor_digests(const InterfaceProfile& profile, const Checkpoint& checkpoint) {
  std::vector<FrozenDigest> out;
  for (const auto& shard : checkpoint.shards())
    for (const auto& t : shard.tensors()) {
      if (!profile.is_frozen_tensor(t.name)) continue;
      Sha256 h;
      h.update(std::string(dtype_name(t.dtype)) + "|" + shape_to_string(t.shape) + "|");
      std::vector<std::byte> chunk(std::min<std::uint64_t>(kChunkBytes, t.byte_size()));
      for (std::uint64_t at = 0; at < t.byte_size(); at += chunk.size()) {
        const auto n = static_cast<std::size_t>(std::min<std::uint64_t>(chunk.size(), t.byte_size() - at));
        shard.read_into(t, std::span<std::byte>(chunk.data(), n), at);
        h.update(std::span<const std::byte>(chunk.data(), n));
      }
      out.push_back({t.name, h.hex_digest()});
    }
  std::sort(out.begin(), out.end(), [](const FrozenDigest& a, const FrozenDigest& b) { return a.name < b.name; });
  return out;
}

bool same_tensor(const Checkpoint& a, const TensorLocation& ta, const Checkpoint& b, const TensorLocation& tb) {
  const TensorInfo& x = *ta.tensor;
  const TensorInfo& y = *tb.tensor;
  if (x.dtype != y.dtype || x.shape != y.shape) return false;
  std::vector<std::byte> ca(std::min<std::uint64_t>(kChunkBytes, x.byte_size())), cb(ca.size());
  for (std::uint64_t at = 0; at < x.byte_size(); at += ca.size()) {
    const auto n = static_cast<std::size_t>(std::min<std::uint64_t>(ca.size(), x.byte_size() - at));
    a.shards()[ta.shard].read_into(x, std::span<std::byte>(ca.data(), n), at);
    b.shards()[tb.shard].read_into(y, std::span<std::byte>(cb.data(), n), at);
    if (!std::equal(ca.begin(), ca.begin() + static_cast<std::ptrdiff_t>(n), cb.begin())) return false;
  }
  return true;
}

std::vector<FrozenDigest> frozen_file_digests(const InterfaceProfile& profile, const std::string& folder) {
  std::vector<FrozenDigest> out;
  for (const auto& file : profile.frozen_files) {
    const fs::path p = fs::path(folder) / file;
    std::error_code ec;
    if (fs::exists(p, ec)) out.push_back({file, sha256_file(p.string())});
  }
  return out;
}

}  // namespace pwmerge

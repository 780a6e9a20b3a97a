#include <pwmerge/formats/hf_cache.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/mapped_file.h>

#include <cstdlib>
#include <filesystem>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

bool is_name_char(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-';
}

bool is_hub_name(const std::string& s) {
  if (s.empty() || s.size() > 96 || s == "." || s == ".." || s.find("..") != std::string::npos) return false;
  for (char c : s)
    if (!is_name_char(c)) return false;
  return true;
}

bool is_commit_hash(const std::string& s) {
  if (s.size() != 40) return false;
  for (char c : s)
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  return true;
}

std::string env(const char* name) {
  const char* v = std::getenv(name);
  return v ? std::string(v) : std::string();
}

}  // namespace

std::optional<HubId> parse_hub_id(const std::string& spec) {
  const auto at = spec.find('@');
  const std::string repo = spec.substr(0, at);
  std::string revision = at == std::string::npos ? "main" : spec.substr(at + 1);
  const auto slash = repo.find('/');
  if (slash == std::string::npos || !is_hub_name(repo.substr(0, slash)) || !is_hub_name(repo.substr(slash + 1))) return std::nullopt;
  if (revision.empty() || revision.size() > 255 || revision.find("..") != std::string::npos || revision.front() == '/' ||
      revision.back() == '/')
    return std::nullopt;
  for (char c : revision)
    if (!is_name_char(c) && c != '/') return std::nullopt;
  return HubId{repo, revision};
}

std::string hub_cache_dir() {
  if (const std::string cache = env("HF_HUB_CACHE"); !cache.empty()) return cache;
  if (const std::string home = env("HF_HOME"); !home.empty()) return (fs::path(home) / "hub").string();
  if (const std::string xdg = env("XDG_CACHE_HOME"); !xdg.empty()) return (fs::path(xdg) / "huggingface" / "hub").string();
  return (fs::path(env("HOME")) / ".cache" / "huggingface" / "hub").string();
}

std::string resolve_hub_snapshot(const HubId& id, const std::string& cache) {
  const std::string folder_name = "models--" + id.repo.substr(0, id.repo.find('/')) + "--" + id.repo.substr(id.repo.find('/') + 1);
  const fs::path repo = fs::path(cache) / folder_name;
  const std::string download = "; download it first (huggingface-cli download " + id.repo +
                               (id.revision == "main" ? std::string() : " --revision " + id.revision) + "); pwmerge never downloads";
  std::error_code ec;
  if (!fs::is_directory(repo, ec))
    throw_error(ErrorCategory::kIo, repo.string(), id.repo + " is not in the Hugging Face cache " + cache + download);
  std::string commit;
  const fs::path ref = repo / "refs" / id.revision;
  if (fs::is_regular_file(ref, ec)) {
    commit = read_small_file(ref.string(), 256);
    while (!commit.empty() && (commit.back() == '\n' || commit.back() == '\r' || commit.back() == ' ')) commit.pop_back();
    if (!is_commit_hash(commit))
      throw_error(ErrorCategory::kFormat, ref.string(), "must hold a 40-character commit hash, got '" + commit + "'");
  } else if (is_commit_hash(id.revision)) {
    commit = id.revision;
  } else {
    throw_error(ErrorCategory::kIo, ref.string(), "revision '" + id.revision + "' of " + id.repo + " is not in the Hugging Face cache" + download);
  }
  const fs::path snapshot = repo / "snapshots" / commit;
  if (!fs::is_directory(snapshot, ec))
    throw_error(ErrorCategory::kIo, snapshot.string(), "snapshot " + commit + " of " + id.repo + " is not in the Hugging Face cache" + download);
  return snapshot.string();
}

std::string resolve_model_path(const std::string& spec) {
  std::error_code ec;
  if (spec.empty() || fs::exists(spec, ec)) return spec;
  const auto id = parse_hub_id(spec);
  return id ? resolve_hub_snapshot(*id, hub_cache_dir()) : spec;
}

}  // namespace pwmerge

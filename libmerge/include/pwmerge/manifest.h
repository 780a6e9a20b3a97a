// pwmerge/manifest.h — pwmerge.json, the record every output carries, as one type.
//
// The compiler fills a Manifest and writes it; verify, verify --recompute and inspect read it
// back through Manifest::from_json, so the file has one definition of its fields:
//
//   {"tool":      {"name": "pwmerge", "version": V, "commit": C},
//    "format":    "checkpoint" | "adapter",
//    "dtype":     "base" | "f32" | "bf16" | "f16",
//    "merge":     the method's record (Merge::record()) and "lambda",
//    "interface": {"profile": {...}, "checks": "enforced" | "disabled",
//                  "frozen_tensors": [{"name", "sha256"}], "frozen_files": [{"name", "sha256", "source"}],
//                  "verified": bool, "problems": [...]}   (no frozen_* lists for the empty profile;
//                                                         problems only when there are some)
//    "inputs":    {"base": {"files": [F]}, "experts": [{"name", "files": [F]}]}   (no base: adapters alone)
//                 + "digests_from_cache": ["base/FILE" | "experts/NAME/FILE"]   (only when any)
//    "outputs":   [F],   F = {"path", "bytes", "sha256"}, paths relative to their folder
//    "modules":   [{"module", "rank", "dropped_energy_fraction", "diagnostics"}]
//    "out_rank":  N,     (adapter output truncated to N only; then every module has its dropped energy)
//    "recipe":    the one-merge recipe this output is, paths relative to the output folder
//                 (recipe.h; `pwmerge run OUT/pwmerge.json` re-runs it)}
//
// Contract
//  * to_json() writes the keys in the order above; from_json(to_json()) gives the manifest back.
//  * from_json() refuses a missing field, a wrong type or an unknown enum value with kFormat
//    naming the file and the field; fields added by later versions are ignored. A frozen file
//    written before sources were recorded reads as source "base".
#pragma once

#include <pwmerge/formats/json.h>
#include <pwmerge/interface.h>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace pwmerge {

inline constexpr std::string_view kManifestName = "pwmerge.json";

enum class OutputFormat { kCheckpoint, kAdapter };
enum class OutputDtype { kBase, kF32, kBF16, kF16 };

std::optional<OutputFormat> parse_output_format(const std::string& name);
const char* output_format_name(OutputFormat format);  // "checkpoint" | "adapter"
std::optional<OutputDtype> parse_output_dtype(const std::string& name);
const char* output_dtype_name(OutputDtype dtype);

struct FileRecord {
  std::string path;  // relative to the folder it lies in
  std::uint64_t bytes = 0;
  std::string sha256;
  bool operator==(const FileRecord&) const = default;
};

struct ExpertInputRecord {
  std::string name;
  std::vector<FileRecord> files;  // the files of the expert pwmerge read, sorted
};

struct FrozenFileRecord {
  std::string name;  // relative path inside the output
  std::string sha256;
  FrozenFileSource source = FrozenFileSource::kBase;
};

// The proof that the frozen action interface came through unchanged.
struct InterfaceRecord {
  InterfaceProfile profile;
  bool checks_enforced = true;  // false: --allow-interface-changes
  bool verified = false;
  std::vector<FrozenDigest> frozen_tensors;  // of the base, name order
  std::vector<FrozenFileRecord> frozen_files;
  std::vector<std::string> problems;  // what was found while the checks were disabled
};

struct ModuleReport {
  std::string module;
  std::int64_t rank = 0;                 // rank of the written update (min(m, n) when dense)
  double dropped_energy_fraction = 0.0;  // adapter output with out_rank
  Json diagnostics = Json::object();     // the method's per-module numbers
};

struct Manifest {
  std::string tool_version;
  std::string tool_commit;
  OutputFormat format = OutputFormat::kCheckpoint;
  OutputDtype dtype = OutputDtype::kBase;
  Json merge = Json::object();  // the method's record, "lambda" last
  InterfaceRecord interface;
  std::optional<std::vector<FileRecord>> base_files;  // none: merged from adapters alone
  std::vector<ExpertInputRecord> experts;
  // Inputs whose digest came from the digest cache (CompileOptions::hash_cache), as "base/FILE"
  // or "experts/NAME/FILE"; the rest were read.
  std::vector<std::string> digests_from_cache;
  std::vector<FileRecord> outputs;   // every file of the output but pwmerge.json, path order
  std::vector<ModuleReport> modules; // module name order
  std::optional<std::int64_t> out_rank;
  Json recipe;  // null: not recorded (outputs of earlier versions, routed merges)

  double lambda() const;
  Json to_json() const;
  static Manifest from_json(const InputJson& document, const std::string& source);
};

// Reads FOLDER/pwmerge.json (kIo when unreadable, kFormat when it does not parse or is malformed).
Manifest read_manifest(const std::string& folder);

}  // namespace pwmerge

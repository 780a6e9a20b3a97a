// verify --recompute: the recorded merge, run again and compared byte for byte.
#include <pwmerge/verify.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/manifest.h>

#include <algorithm>
#include <filesystem>
#include <unistd.h>

#include "same_file_bytes.h"

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

// Removes the scratch output on every path out, an exception included.
struct ScratchFolder {
  fs::path path;
  ~ScratchFolder() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
};

}  // namespace

void recompute_output(const CompileRequest& request, const std::string& merged_folder, const Manifest& manifest, VerifyReport* report) {
  CompileOptions options;
  options.format = manifest.format;
  options.dtype = manifest.dtype;
  options.out_rank = manifest.out_rank;
  CompileRequest again = request;
  again.lambdas = {manifest.lambda()};

  const fs::path merged = fs::absolute(merged_folder).lexically_normal();
  ScratchFolder scratch{merged.parent_path() / (".pwmerge-recompute-" + merged.filename().string() + "-" + std::to_string(::getpid()))};
  options.out_dir = scratch.path.string();
  compile(again, options);

  const auto ours = regular_files_below(merged.string()), theirs = regular_files_below(scratch.path.string());
  for (const auto& f : ours)
    if (!std::binary_search(theirs.begin(), theirs.end(), f)) report->problems.push_back("recomputed merge has no " + f);
  for (const auto& f : theirs) {
    if (!std::binary_search(ours.begin(), ours.end(), f)) {
      report->problems.push_back("recomputed merge writes " + f + ", which the output lacks");
      continue;
    }
    if (f == kManifestName) {
      // The documents as written (a key the struct does not know counts too), by value, with
      // the tool entry aside (another pwmerge version may re-run it) and the recipe point (it
      // records where the inputs were found, "inputs" what they are).
      const auto comparable = [](const fs::path& file) {
        InputJson j = read_json_file(file.string());
        j.erase("tool");
        j.erase("recipe");
        // Where a digest came from is not what it is: the recompute read every input file,
        // so a recorded digest taken from the digest cache is checked against the file here.
        if (const auto inputs = j.find("inputs"); inputs != j.end() && inputs->is_object()) inputs->erase("digests_from_cache");
        return j;
      };
      const InputJson recorded = comparable(merged / f), recomputed = comparable(scratch.path / f);
      if (recorded != recomputed) {
        std::string first;  // the first top-level entry that differs, to point at the cause
        for (const auto& [key, value] : recomputed.items())
          if (first.empty() && (!recorded.contains(key) || recorded.at(key) != value)) first = key;
        report->problems.push_back("recomputed manifest differs from " + f + " in '" + (first.empty() ? "?" : first) +
                                   "' (the tool version aside)" + (first == "inputs" ? ": the inputs given are not the recorded ones" : ""));
      }
    } else if (!detail::same_file_bytes(merged / f, scratch.path / f)) {
      report->problems.push_back("recomputed merge differs from the output in " + f);
    }
  }
}

}  // namespace pwmerge

// pwmerge/verify.h — re-checks a merged output against its manifest and its base.
//
// Checks, each adding a problem line when it fails:
//  * pwmerge.json exists and parses (a manifest that does not parse is a problem, not an
//    error); every output file it lists exists with the recorded size and sha256, no unlisted
//    file sits beside them, and the output holds no special file, dangling link or empty folder;
//  * the interface profile the manifest records is the one the base calls for (derived
//    independently, see verify_output), and the checks below use the derived one;
//  * the base given is the base the output was made from (sha256 of every base file);
//  * the manifest says the frozen interface was enforced and verified;
//  * every frozen tensor of the base is bit-identical in a checkpoint output (dtype, shape,
//    bytes), no adapter output puts a LoRA on a frozen tensor, and every frozen file is as the
//    manifest records it: source "base" equal to the base's byte for byte, source "experts"
//    matching the recorded sha256, which must be the first expert's recorded input; a frozen
//    file of the base that the manifest does not account for is a problem.
// Contract: verify_output() throws only for unreadable inputs that prevent checking at all
// (kIo / kFormat); findings are returned, never thrown.
//
// recompute_output() goes further: the merge the manifest records is run again from the
// inputs given, so that a manifest cannot claim a merge that did not happen.
#pragma once

#include <pwmerge/compiler.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/manifest.h>

#include <string>
#include <vector>

namespace pwmerge {

struct VerifyReport {
  std::vector<std::string> problems;
  std::size_t files_checked = 0;
  std::size_t frozen_tensors_checked = 0;
  std::size_t frozen_files_checked = 0;
  bool ok() const { return problems.empty(); }
};

// `interface_spec` (auto | none | gr00t-n1.5 | FILE) names the interface to check; auto derives
// it from the base (and the output's experiment_cfg/metadata.json) as static does, never only
// from the manifest.
VerifyReport verify_output(const std::string& base_folder, const std::string& merged_folder, const std::string& interface_spec = "auto");

// Runs `request` (the bank, base, interface and the Merge rebuilt from the manifest's record;
// its lambdas are ignored) with the format, dtype, out_rank and lambda that `manifest` (the
// pwmerge.json of `merged_folder`) records, into a scratch folder beside it, then compares:
// the same file list, every file byte for byte, pwmerge.json by value with its "tool" entry
// (another pwmerge version may re-run it) and its "recipe" (where the inputs were found; the
// "inputs" digests say what they are) aside. Each difference is appended to `report` naming the file; the
// scratch folder is removed whatever happens. Throws what compile() throws.
void recompute_output(const CompileRequest& request, const std::string& merged_folder, const Manifest& manifest, VerifyReport* report);

}  // namespace pwmerge

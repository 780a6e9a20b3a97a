#include <pwmerge/verify.h>

#include <pwmerge/compiler.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/formats/sha256.h>
#include <pwmerge/interface.h>
#include <pwmerge/manifest.h>

#include <filesystem>
#include <set>

#include "interface_proof.h"

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

void check_listed_files(const std::vector<FileRecord>& listed, const std::string& folder, const std::string& what, VerifyReport& report) {
  const auto listed_files = regular_files_below(folder);
  std::set<std::string> present(listed_files.begin(), listed_files.end());
  present.erase(std::string(kManifestName));
  for (const auto& entry : listed) {
    const fs::path full = fs::path(folder) / entry.path;
    report.files_checked += 1;
    std::error_code ec;
    if (!present.erase(entry.path)) {
      report.problems.push_back(what + " file " + entry.path + " listed in the manifest is missing");
      continue;
    }
    if (fs::file_size(full, ec) != entry.bytes || sha256_file(full.string()) != entry.sha256)
      report.problems.push_back(what + " file " + entry.path + " does not match its sha256 in the manifest");
  }
  for (const auto& extra : present) report.problems.push_back(what + " file " + extra + " is not listed in the manifest");
}

// What a folder of regular files (which the manifest lists) may not hold: special files,
// dangling or looping links and empty folders are all refused, never silently skipped.
void check_irregular_entries(const std::string& folder, VerifyReport& report) {
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(folder, ec); !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    const fs::path& p = it->path();
    const std::string rel = p.lexically_relative(folder).generic_string();
    const auto status = fs::status(p, ec);
    if (ec || !fs::exists(status)) {
      report.problems.push_back("output entry " + rel + " is a dangling or looping symbolic link");
      ec.clear();
    } else if (fs::is_directory(status)) {
      if (fs::is_empty(p, ec)) report.problems.push_back("output folder " + rel + " is empty and not listed in the manifest");
    } else if (!fs::is_regular_file(status)) {
      report.problems.push_back("output entry " + rel + " is not a regular file");
    }
  }
  if (ec) report.problems.push_back("cannot walk " + folder + ": " + ec.message());
}

// The interface the base (and the output) call for, independently of the manifest: a forged
// manifest cannot switch the checks off by recording the profile "none".
InterfaceProfile expected_profile(const std::string& spec, const std::string& base_folder, const std::string& merged_folder) {
  InterfaceProfile p = resolve_profile(spec, &base_folder, {});
  std::error_code ec;
  if (spec == "auto" && p.empty() && fs::exists(fs::path(merged_folder) / kGr00tMetadataPath, ec)) p = builtin_gr00t_n15_profile();
  return p;
}

bool same_profile(const InterfaceProfile& a, const InterfaceProfile& b) {
  return a.name == b.name && a.frozen_tensors == b.frozen_tensors && a.frozen_files == b.frozen_files;
}

}  // namespace

VerifyReport verify_output(const std::string& base_folder, const std::string& merged_folder, const std::string& interface_spec) {
  VerifyReport report;
  const fs::path manifest_path = fs::path(merged_folder) / kManifestName;
  std::error_code ec;
  if (!fs::is_directory(merged_folder, ec)) throw_error(ErrorCategory::kIo, merged_folder, "is not a folder");
  if (!fs::is_directory(base_folder, ec)) throw_error(ErrorCategory::kIo, base_folder, "is not a checkpoint folder");
  if (!fs::exists(manifest_path, ec)) {
    report.problems.push_back("no " + std::string(kManifestName) + " in " + merged_folder + "; it was not written by pwmerge");
    return report;
  }
  const InterfaceProfile expected = expected_profile(interface_spec, base_folder, merged_folder);
  InputJson document;
  try {
    document = read_json_file(manifest_path.string());
  } catch (const Error& e) {
    report.problems.push_back(std::string(kManifestName) + " does not parse: " + e.what());
    return report;
  }
  Manifest manifest;
  try {
    manifest = Manifest::from_json(document, manifest_path.string());
  } catch (const Error& e) {
    report.problems.push_back(std::string(kManifestName) + " is malformed: " + e.what());
    return report;
  }
  auto add = [&report](std::vector<std::string> found) { report.problems.insert(report.problems.end(), found.begin(), found.end()); };
  check_irregular_entries(merged_folder, report);
  check_listed_files(manifest.outputs, merged_folder, "output", report);
  if (manifest.base_files) check_listed_files(*manifest.base_files, base_folder, "base", report);
  else report.problems.push_back("the manifest records no base; this output was merged from adapters alone");

  const InterfaceRecord& interface = manifest.interface;
  if (!interface.checks_enforced) report.problems.push_back("the merge ran with the interface checks disabled (--allow-interface-changes)");
  if (!interface.verified) report.problems.push_back("the manifest records that the frozen interface was not preserved");
  if (!same_profile(interface.profile, expected))
    report.problems.push_back("the manifest records the interface profile '" + interface.profile.name + "' but the base calls for '" + expected.name +
                              "' (verify --interface names another)");
  const InterfaceProfile& profile = expected;  // checked as the base calls for, whatever the manifest says
  if (profile.empty()) return report;
  const Checkpoint base = Checkpoint::open(base_folder);
  if (manifest.format == OutputFormat::kCheckpoint) {
    add(detail::frozen_tensor_problems(profile, base, Checkpoint::open(merged_folder), &report.frozen_tensors_checked));
  } else {
    std::vector<std::string> adapted;
    const PeftAdapter adapter = PeftAdapter::open(merged_folder);
    for (const auto& m : adapter.modules()) adapted.push_back(m.module + ".weight");
    report.frozen_tensors_checked += adapted.size();
    add(detail::frozen_lora_problems(profile, adapted));
  }
  // Frozen files as the manifest records them: the experts' shared file, or the base's.
  std::set<std::string> recorded_files;
  for (const auto& f : interface.frozen_files) {
    recorded_files.insert(f.name);
    report.frozen_files_checked += 1;
    const fs::path output_copy = fs::path(merged_folder) / f.name;
    if (f.source == FrozenFileSource::kBase) {
      const fs::path base_copy = fs::path(base_folder) / f.name;
      if (!fs::exists(base_copy, ec)) report.problems.push_back("frozen file " + f.name + " is recorded as the base's, but the base has none");
      else add(detail::frozen_file_problems(output_copy, f.name, sha256_file(base_copy.string()), "base's copy"));
      continue;
    }
    add(detail::frozen_file_problems(output_copy, f.name, f.sha256, "experts' copy recorded in the manifest"));
    bool from_first_expert = false;
    if (!manifest.experts.empty())
      for (const auto& input : manifest.experts.front().files) from_first_expert = from_first_expert || (input.path == f.name && input.sha256 == f.sha256);
    if (!from_first_expert) report.problems.push_back("frozen file " + f.name + " is not the first expert's file recorded among the inputs");
  }
  for (const auto& file : profile.frozen_files)
    if (fs::exists(fs::path(base_folder) / file, ec) && !recorded_files.count(file))
      report.problems.push_back("frozen file " + file + " of the base is not accounted for in the manifest");
  return report;
}

}  // namespace pwmerge

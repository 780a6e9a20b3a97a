// pwmerge verify — re-checks a merged output against its manifest and its base.
#include "common.h"

#include <pwmerge/formats/hf_cache.h>
#include <pwmerge/verify.h>

#include <cstdio>

namespace pwmerge::cli {

Command add_verify(CLI::App& app) {
  auto* cmd = app.add_subcommand("verify", "Re-check a merged output: manifest hashes and the frozen interface against the base");
  auto base = std::make_shared<std::string>();
  auto merged = std::make_shared<std::string>();
  auto json = std::make_shared<bool>(false);
  auto interface = std::make_shared<std::string>("auto");
  cmd->add_option("--base", *base, "The base checkpoint the output was merged from (a folder or a Hub id in the local Hugging Face cache)")->required();
  cmd->add_option("MERGED_DIR", *merged, "Output folder written by pwmerge")->required();
  cmd->add_option("--interface", *interface,
                  "Frozen action interface to check: auto (derived from the base, as static does), none, gr00t-n1.5 or a profile JSON file")
      ->capture_default_str();
  cmd->add_flag("--json", *json, "Print JSON on stdout");
  return {cmd, [=] {
            const VerifyReport report = verify_output(resolve_model_path(*base), *merged, *interface);
            if (*json) {
              Json out = {{"ok", report.ok()}, {"problems", report.problems}, {"files_checked", report.files_checked},
                          {"frozen_tensors_checked", report.frozen_tensors_checked},
                          {"frozen_files_checked", report.frozen_files_checked}};
              std::printf("%s\n", out.dump(2).c_str());
            } else if (report.ok()) {
              const auto plural = [](std::size_t n) { return n == 1 ? "" : "s"; };
              std::printf("verified %s: %zu files match the manifest, %zu frozen tensor%s identical to the base, %zu frozen file%s as recorded\n",
                          merged->c_str(), report.files_checked, report.frozen_tensors_checked, plural(report.frozen_tensors_checked),
                          report.frozen_files_checked, plural(report.frozen_files_checked));
            } else {
              for (const auto& p : report.problems) std::fprintf(stderr, "pwmerge: verify: %s\n", p.c_str());
            }
            return report.ok() ? kExitOk : kExitVerifyFailed;
          }};
}

}  // namespace pwmerge::cli

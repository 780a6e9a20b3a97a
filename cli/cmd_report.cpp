// pwmerge report DIR — every unit a recipe's runs wrote under DIR (any shard, any process)
// gathered into report.json, report.csv and report.html (report.h).
#include "common.h"
#include "report.h"

#include <cstdio>
#include <filesystem>

namespace pwmerge::cli {

Command add_report(CLI::App& app) {
  auto* cmd = app.add_subcommand("report", "Gather a recipe's results (DIR/results/) into DIR/report.{json,csv,html}");
  auto dir = std::make_shared<std::string>();
  cmd->add_option("dir", *dir, "A recipe's output.dir")->required();
  return {cmd, [dir] {
            const std::size_t rows = write_report(*dir);
            std::printf("wrote %s/report.{json,csv,html}: %zu outputs\n", dir->c_str(), rows);
            return kExitOk;
          }};
}

}  // namespace pwmerge::cli

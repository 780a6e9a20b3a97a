// The recipe's evaluation hook: one process per written output, run without a shell.
#pragma once

#include <pwmerge/formats/json.h>

#include <string>
#include <vector>

namespace pwmerge::cli {

struct HookOutcome {
  bool ok = false;        // exited 0 in time and wrote a JSON object to {result}
  std::string problem;    // why not, one line
  int exit_code = -1;     // -1: killed or not started
  double seconds = 0;
  Json scores = Json::object();  // the object's numeric top-level entries
};

// Runs `argv` with "{output}" and "{result}" replaced inside every word, stdin from /dev/null,
// stdout and stderr appended to `log_path`; kills its process group after `timeout_s`.
// `result_path` is removed first, so a stale file never passes for this run's. Never throws
// for the hook's own failures (they are the outcome); an interrupt of pwmerge kills the hook
// and is rethrown.
HookOutcome run_hook(const std::vector<std::string>& argv, const std::string& output, const std::string& result_path,
                     const std::string& log_path, double timeout_s);

}  // namespace pwmerge::cli

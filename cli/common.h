// Shared pieces of the pwmerge subcommands: exit codes, option parsing helpers, resource use.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/json.h>

#include <CLI/CLI.hpp>

#include <chrono>
#include <string>
#include <vector>

namespace pwmerge::cli {

inline constexpr int kExitOk = 0;
inline constexpr int kExitError = 1;
inline constexpr int kExitUsage = 2;
inline constexpr int kExitVerifyFailed = 3;

// Thrown by subcommands for a usage problem found after parsing (exit code 2).
struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};


// The experts from --expert NAME=DIR | DIR (repeated) or --experts-dir.
std::vector<ExpertSource> expert_folders(const std::vector<std::string>& experts, const std::string& experts_dir);

struct ResourceUse {
  double wall_s = 0, cpu_s = 0;
  std::uint64_t peak_rss_bytes = 0;
  Json to_json() const;
};
class Stopwatch {
 public:
  Stopwatch();
  double seconds() const;
  ResourceUse use() const;

 private:
  std::chrono::steady_clock::time_point start_;
};

// Prints "\r[=====    ] done/total what" on stderr when it is a terminal (and logging is on);
// silent otherwise.
class ProgressBar {
 public:
  explicit ProgressBar(std::string what);
  ~ProgressBar();
  void update(std::size_t done, std::size_t total);

 private:
  std::string what_;
  bool enabled_;
  bool drawn_ = false;
};

void log_line(const std::string& text);  // stderr, prefixed "pwmerge: "; nothing after set_logging(false)
void set_logging(bool enabled);

// SIGINT / SIGTERM only set a flag; long-running commands poll it between modules and throw,
// so staged outputs are removed by their destructors and the destination stays untouched.
void install_interrupt_handlers();
void throw_if_interrupted();
bool interrupt_requested();  // for loops that stop gracefully instead (serve)

// Subcommands: each registers its options and returns the function to run after parsing.
struct Command {
  CLI::App* app;
  std::function<int()> run;
};
Command add_synth(CLI::App& app);
Command add_static(CLI::App& app);
Command add_inspect(CLI::App& app);
Command add_verify(CLI::App& app);
Command add_route(CLI::App& app);
Command add_calib(CLI::App& app);
Command add_methods(CLI::App& app);
Command add_serve(CLI::App& app);  // PWMERGE_WITH_SERVE builds only
Command add_run(CLI::App& app);
Command add_report(CLI::App& app);

}  // namespace pwmerge::cli

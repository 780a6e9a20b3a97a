// pwmerge — command-line front end. Parsing and exit codes live here; the work is in libmerge.
#include "common.h"

#include <pwmerge/error.h>
#include <pwmerge/version.h>

#include <cstdio>
#include <new>
#include <malloc.h>

int main(int argc, char** argv) {
  using namespace pwmerge::cli;
  // Module-sized buffers (tens of MB) come and go for every module: keep freed memory in the
  // heap instead of returning it with munmap, or every module pays its page faults again.
  // One arena: worker threads' arenas cap at 64 MiB and would mmap every larger buffer anew.
  mallopt(M_MMAP_THRESHOLD, 1 << 30);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  mallopt(M_ARENA_MAX, 1);
  CLI::App app{"pwmerge: merge banks of LoRA experts into one deployable policy, keeping the action interface frozen"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("pwmerge ") + pwmerge::kVersion + " (" + pwmerge::kGitCommit + ")");
  std::vector<Command> commands = {add_synth(app), add_static(app), add_inspect(app), add_verify(app), add_route(app)};
#ifdef PWMERGE_WITH_SERVE
  commands.push_back(add_serve(app));  // built where LCM is (PWMERGE_SERVE)
#endif
  for (auto add : {add_calib, add_methods, add_run, add_report}) commands.push_back(add(app));
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? kExitOk : kExitUsage;
  }
  install_interrupt_handlers();
  try {
    for (const auto& command : commands)
      if (command.app->parsed()) return command.run();
  } catch (const UsageError& e) {
    std::fprintf(stderr, "pwmerge: usage error: %s (see --help)\n", e.what());
    return kExitUsage;
  } catch (const pwmerge::Error& e) {
    std::fprintf(stderr, "pwmerge: error: %s\n", e.what());
    return e.category() == pwmerge::ErrorCategory::kUsage ? kExitUsage : kExitError;
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "pwmerge: error: out of memory (the library names the tensor where it can; try fewer --threads)\n");
    return kExitError;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pwmerge: error: %s\n", e.what());
    return kExitError;
  }
  return kExitUsage;
}

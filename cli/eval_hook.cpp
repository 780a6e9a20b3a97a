#include "eval_hook.h"

#include "common.h"

#include <pwmerge/error.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <thread>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

namespace pwmerge::cli {
namespace {

std::string substituted(std::string word, const std::string& output, const std::string& result) {
  for (const auto& [key, value] : {std::pair<std::string, const std::string&>{"{output}", output}, {"{result}", result}})
    for (std::size_t at = word.find(key); at != std::string::npos; at = word.find(key, at + value.size())) word.replace(at, key.size(), value);
  return word;
}

}  // namespace

HookOutcome run_hook(const std::vector<std::string>& argv_template, const std::string& output, const std::string& result_path,
                     const std::string& log_path, double timeout_s) {
  HookOutcome outcome;
  std::error_code ec;
  std::filesystem::remove(result_path, ec);
  std::vector<std::string> words;
  for (const auto& w : argv_template) words.push_back(substituted(w, output, result_path));
  std::vector<char*> argv;
  for (auto& w : words) argv.push_back(w.data());
  argv.push_back(nullptr);
  const int log = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (log < 0) {
    outcome.problem = "cannot open the hook's log " + log_path + ": " + std::strerror(errno);
    return outcome;
  }
  const auto start = std::chrono::steady_clock::now();
  const pid_t pid = ::fork();
  if (pid == 0) {  // the child: its own process group, so a timeout kills what it starts too
    ::setpgid(0, 0);
    const int null_in = ::open("/dev/null", O_RDONLY);
    ::dup2(null_in, STDIN_FILENO);
    ::dup2(log, STDOUT_FILENO);
    ::dup2(log, STDERR_FILENO);
    ::execvp(argv[0], argv.data());
    // Only async-signal-safe calls after fork in a threaded process: a fixed message.
    static const char message[] = "pwmerge: the evaluation hook's program could not be started (execvp failed)\n";
    (void)!::write(STDERR_FILENO, message, sizeof message - 1);
    ::_exit(127);
  }
  ::close(log);
  if (pid < 0) {
    outcome.problem = std::string("cannot start the hook: ") + std::strerror(errno);
    return outcome;
  }
  ::setpgid(pid, pid);
  int status = 0;
  bool timed_out = false;
  while (true) {
    const pid_t done = ::waitpid(pid, &status, WNOHANG);
    if (done == pid) break;
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (interrupt_requested() || elapsed > timeout_s) {
      timed_out = !interrupt_requested();
      ::kill(-pid, SIGKILL);
      ::waitpid(pid, &status, 0);
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  outcome.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  throw_if_interrupted();
  if (timed_out) {
    outcome.problem = "the hook ran past its timeout of " + std::to_string(timeout_s) + " s and was killed";
    return outcome;
  }
  if (WIFEXITED(status)) outcome.exit_code = WEXITSTATUS(status);
  if (outcome.exit_code != 0) {
    outcome.problem = WIFSIGNALED(status) ? "the hook was killed by signal " + std::to_string(WTERMSIG(status))
                                          : "the hook exited with status " + std::to_string(outcome.exit_code) + " (its output is in " + log_path + ")";
    return outcome;
  }
  try {
    const InputJson result = read_json_file(result_path);
    if (!result.is_object()) throw std::runtime_error("it is not a JSON object");
    for (const auto& [key, value] : result.items())
      if (value.is_number()) outcome.scores[key] = value.get<double>();
  } catch (const std::exception& e) {
    outcome.problem = "the hook exited 0 but its result " + result_path + " is not a readable JSON object: " + e.what();
    return outcome;
  }
  outcome.ok = true;
  return outcome;
}

}  // namespace pwmerge::cli

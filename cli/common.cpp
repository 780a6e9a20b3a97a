#include "common.h"

#include <pwmerge/bank.h>

#include <pwmerge/cancel.h>
#include <pwmerge/error.h>

#include <atomic>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <ctime>
#include <sys/resource.h>
#include <unistd.h>

namespace pwmerge::cli {

std::vector<ExpertSource> expert_folders(const std::vector<std::string>& experts, const std::string& experts_dir) {
  if (!experts.empty() && !experts_dir.empty()) throw UsageError("--expert and --experts-dir exclude each other");
  if (experts.empty() && experts_dir.empty()) throw UsageError("give the experts with --expert DIR (repeated) or --experts-dir DIR");
  if (experts.empty()) return list_expert_folders(experts_dir);
  std::vector<ExpertSource> out;
  for (const auto& e : experts) out.push_back(parse_expert_argument(e));
  return out;
}

namespace {
std::atomic<bool> g_logging{true};  // log lines and progress bars
}  // namespace

Json ResourceUse::to_json() const { return {{"wall_s", wall_s}, {"cpu_s", cpu_s}, {"peak_rss_bytes", peak_rss_bytes}}; }

Stopwatch::Stopwatch() : start_(std::chrono::steady_clock::now()) {}
double Stopwatch::seconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}
ResourceUse Stopwatch::use() const {
  ResourceUse u;
  u.wall_s = seconds();
  struct rusage ru {};
  ::getrusage(RUSAGE_SELF, &ru);
  u.cpu_s = static_cast<double>(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) + 1e-6 * static_cast<double>(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
  u.peak_rss_bytes = static_cast<std::uint64_t>(ru.ru_maxrss) * 1024;  // Linux reports KiB
  return u;
}

ProgressBar::ProgressBar(std::string what)
    : what_(std::move(what)), enabled_(g_logging.load(std::memory_order_relaxed) && ::isatty(STDERR_FILENO) == 1) {}
ProgressBar::~ProgressBar() {
  if (drawn_) std::fputc('\n', stderr);
}
void ProgressBar::update(std::size_t done, std::size_t total) {
  if (!enabled_ || total == 0) return;
  constexpr int kWidth = 30;
  const int filled = static_cast<int>(kWidth * done / total);
  std::fprintf(stderr, "\r[%.*s%*s] %zu/%zu %s", filled, "==============================", kWidth - filled, "", done, total, what_.c_str());
  std::fflush(stderr);
  drawn_ = true;
}

void set_logging(bool enabled) { g_logging.store(enabled, std::memory_order_relaxed); }

void log_line(const std::string& text) {
  if (g_logging.load(std::memory_order_relaxed)) std::fprintf(stderr, "pwmerge: %s\n", text.c_str());
}

namespace {
extern "C" void on_interrupt(int) { request_cancel(); }
}  // namespace

void install_interrupt_handlers() {
  std::signal(SIGINT, on_interrupt);
  std::signal(SIGTERM, on_interrupt);
}

void throw_if_interrupted() { throw_if_cancelled(); }

bool interrupt_requested() { return cancel_requested(); }

}  // namespace pwmerge::cli

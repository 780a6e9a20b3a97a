#include <pwmerge/cancel.h>

#include <pwmerge/error.h>

#include <atomic>

namespace pwmerge {
namespace {
std::atomic<bool> g_cancelled{false};
static_assert(std::atomic<bool>::is_always_lock_free, "request_cancel() must be async-signal-safe");
}  // namespace

void request_cancel() noexcept { g_cancelled.store(true, std::memory_order_relaxed); }
bool cancel_requested() noexcept { return g_cancelled.load(std::memory_order_relaxed); }
void clear_cancel_request() noexcept { g_cancelled.store(false, std::memory_order_relaxed); }
void throw_if_cancelled() {
  if (cancel_requested()) throw Error(ErrorCategory::kIo, "", "", Error::kNoOffset, "interrupted; nothing was written");
}

}  // namespace pwmerge

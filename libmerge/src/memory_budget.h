// The bytes of module working sets the compiler's workers may hold at once. Each worker holds
// its module's estimate (Merge::working_set_bytes) while it computes the update; a module waits
// while the others it would join exceed the budget, and runs alone when it exceeds the budget
// by itself. So a bank whose modules are large (a Core Space of 144 experts holds 144 cores of
// 1152 x 1152 doubles, 1.5 GB) merges one module at a time instead of one per thread, and a bank
// of small modules keeps every thread busy. Private to the compiler.
#pragma once

#include <algorithm>
#include <condition_variable>
#include <cstdint>
#include <mutex>

namespace pwmerge::detail {

class MemoryBudget {
 public:
  explicit MemoryBudget(std::uint64_t bytes) : limit_(bytes) {}

  class Hold {
   public:
    Hold(MemoryBudget& budget, std::uint64_t bytes) : budget_(budget), bytes_(bytes) {}
    ~Hold() { budget_.release(bytes_); }
    Hold(const Hold&) = delete;
    Hold& operator=(const Hold&) = delete;

   private:
    MemoryBudget& budget_;
    std::uint64_t bytes_;
  };

  // Waits until `bytes` fits beside what is held, or nothing is held.
  [[nodiscard]] Hold hold(std::uint64_t bytes) {
    std::unique_lock lock(mutex_);
    freed_.wait(lock, [&] { return held_ == 0 || bytes <= limit_ - std::min(held_, limit_); });
    held_ += bytes;
    return Hold(*this, bytes);
  }

 private:
  void release(std::uint64_t bytes) {
    {
      std::lock_guard lock(mutex_);
      held_ -= bytes;
    }
    freed_.notify_all();
  }

  const std::uint64_t limit_;
  std::uint64_t held_ = 0;
  std::mutex mutex_;
  std::condition_variable freed_;
};

}  // namespace pwmerge::detail

// Jobs 0..count-1 run on a thread pool a bounded window ahead of one consumer that takes their
// results in order: at most `window` jobs are submitted and not yet taken, so however many
// modules a compile has, only a window of their results exists at once. The compiler's
// checkpoint and adapter writers both consume modules this way, in the order their files need
// them. Private to the compiler.
#pragma once

#include <pwmerge/error.h>

#include "thread_pool.h"

#include <cstddef>
#include <functional>
#include <future>
#include <vector>

namespace pwmerge::detail {

template <typename Result>
class Lookahead {
 public:
  Lookahead(ThreadPool& pool, std::size_t count, std::size_t window, std::function<Result(std::size_t)> job)
      : pool_(pool), window_(window), job_(std::move(job)), futures_(count) {
    PWM_ASSERT(window_ >= 1);
  }
  // Jobs refer to the consumer's state (and to job_): on an early exit (an error, an interrupt)
  // every submitted job finishes before that state goes. At most `window` of them.
  ~Lookahead() {
    for (auto& f : futures_)
      if (f.valid()) f.wait();
  }
  Lookahead(const Lookahead&) = delete;
  Lookahead& operator=(const Lookahead&) = delete;

  // The result of job k: k = 0, 1, 2, ... each once. Submits the jobs up to k + window - 1 first.
  Result take(std::size_t k) {
    PWM_ASSERT(k == taken_ && k < futures_.size());
    for (; submitted_ < futures_.size() && submitted_ < k + window_; ++submitted_)
      futures_[submitted_] = pool_.submit([this, i = submitted_] { return job_(i); });
    ++taken_;
    return futures_[k].get();
  }

 private:
  ThreadPool& pool_;
  const std::size_t window_;
  const std::function<Result(std::size_t)> job_;
  std::vector<std::future<Result>> futures_;
  std::size_t submitted_ = 0, taken_ = 0;
};

}  // namespace pwmerge::detail

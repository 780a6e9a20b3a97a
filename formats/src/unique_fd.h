// A file descriptor closed when it goes out of scope, so no error path leaks one.
#pragma once

#include <unistd.h>

namespace pwmerge::detail {

struct UniqueFd {
  int fd = -1;
  UniqueFd() = default;
  explicit UniqueFd(int descriptor) : fd(descriptor) {}
  UniqueFd(const UniqueFd&) = delete;
  UniqueFd& operator=(const UniqueFd&) = delete;
  ~UniqueFd() {
    if (fd >= 0) ::close(fd);
  }
};

}  // namespace pwmerge::detail

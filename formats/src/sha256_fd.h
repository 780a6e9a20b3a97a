// The digest of an open file, read from its current offset to its end through one buffer.
#pragma once

#include <string>

namespace pwmerge::detail {

std::string sha256_fd(int fd, const std::string& path);  // path: for error messages

}  // namespace pwmerge::detail

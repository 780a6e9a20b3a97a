#include <pwmerge/error.h>

#include <cstdio>
#include <cstdlib>

namespace pwmerge {

const char* category_name(ErrorCategory category) {
  switch (category) {
    case ErrorCategory::kIo: return "io";
    case ErrorCategory::kFormat: return "format";
    case ErrorCategory::kShape: return "shape";
    case ErrorCategory::kDtype: return "dtype";
    case ErrorCategory::kConfig: return "config";
    case ErrorCategory::kNumeric: return "numeric";
    case ErrorCategory::kInterface: return "interface";
    case ErrorCategory::kUsage: return "usage";
    case ErrorCategory::kUnsupported: return "unsupported";
  }
  return "unknown";
}

namespace {
std::string compose(const std::string& path, const std::string& tensor, std::uint64_t offset,
                    const std::string& detail) {
  std::string message = path;
  if (!tensor.empty()) {
    if (!message.empty()) message.append(": ");
    message.append("tensor '").append(tensor).append("'");
  }
  if (offset != Error::kNoOffset) message.append(" at byte ").append(std::to_string(offset));
  if (!message.empty()) message.append(": ");
  message.append(detail);
  return message;
}
}  // namespace

Error::Error(ErrorCategory category, std::string path, std::string tensor, std::uint64_t offset,
             const std::string& detail)
    : std::runtime_error(compose(path, tensor, offset, detail)),
      category_(category),
      path_(std::move(path)),
      tensor_(std::move(tensor)),
      offset_(offset),
      detail_(detail) {}

void throw_error(ErrorCategory category, const std::string& path, const std::string& detail) {
  throw Error(category, path, "", Error::kNoOffset, detail);
}

void throw_tensor_error(ErrorCategory category, const std::string& path, const std::string& tensor,
                        const std::string& detail) {
  throw Error(category, path, tensor, Error::kNoOffset, detail);
}

void assert_fail(const char* expr, const char* file, int line) {
  std::fprintf(stderr, "pwmerge: internal invariant violated: %s (%s:%d)\n", expr, file, line);
  std::abort();
}

std::string abbreviated(std::string_view text, std::size_t max) {
  if (text.size() <= max) return std::string(text);
  return std::string(text.substr(0, max)) + "... (" + std::to_string(text.size()) + " bytes)";
}

}  // namespace pwmerge

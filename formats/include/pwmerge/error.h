// pwmerge/error.h — the one error type of pwmerge, and the invariant check.
//
// Contract
//  * Every problem with user data or user input (a corrupt file, a missing field, a shape that
//    does not fit, a non-finite value, a bad option) throws pwmerge::Error. The message is one
//    line, names the file (path), the tensor or field, and the numbers involved; the category
//    lets the CLI choose an exit code. Only cli/main.cpp catches it.
//  * Broken internal invariants are bugs, not data problems: PWM_ASSERT aborts with the
//    expression and file:line, in every build type.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>

namespace pwmerge {

enum class ErrorCategory {
  kIo,       // the operating system refused (open, read, write, rename, mmap)
  kFormat,   // bytes that do not follow the file format
  kShape,    // shapes or ranks that do not fit together
  kDtype,    // an element type that cannot be used here
  kConfig,   // a configuration field (adapter_config.json, profile, options) that is invalid
  kNumeric,  // NaN/Inf, a failed factorisation
  kInterface,  // the frozen action interface would change
  kUsage,    // the caller asked for something inconsistent
  kUnsupported,  // valid input that pwmerge cannot merge exactly (yet)
};

const char* category_name(ErrorCategory category);

class Error : public std::runtime_error {
 public:
  static constexpr std::uint64_t kNoOffset = ~std::uint64_t{0};

  // `path`, `tensor` may be empty and `offset` kNoOffset when they do not apply.
  Error(ErrorCategory category, std::string path, std::string tensor, std::uint64_t offset,
        const std::string& detail);

  ErrorCategory category() const { return category_; }
  const std::string& path() const { return path_; }
  const std::string& tensor() const { return tensor_; }
  std::uint64_t offset() const { return offset_; }
  const std::string& detail() const { return detail_; }

 private:
  ErrorCategory category_;
  std::string path_;
  std::string tensor_;
  std::uint64_t offset_;
  std::string detail_;
};

// A name or value taken from an input, cut to `max` bytes ("..." and the full length added) so
// that a hostile 40 KB key still gives a one-line message.
std::string abbreviated(std::string_view text, std::size_t max = 96);

// Shorthands for the common shapes of an error.
[[noreturn]] void throw_error(ErrorCategory category, const std::string& path,
                              const std::string& detail);
[[noreturn]] void throw_tensor_error(ErrorCategory category, const std::string& path,
                                     const std::string& tensor, const std::string& detail);

[[noreturn]] void assert_fail(const char* expr, const char* file, int line);

}  // namespace pwmerge

#define PWM_ASSERT(expr) ((expr) ? (void)0 : ::pwmerge::assert_fail(#expr, __FILE__, __LINE__))

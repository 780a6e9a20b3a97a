#include <pwmerge/formats/pattern.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/limits.h>

#include <re2/re2.h>

namespace pwmerge {

Pattern Pattern::compile(const std::string& pattern, const std::string& source, const std::string& field) {
  if (pattern.size() > limits::kMaxRegexBytes)
    throw_error(ErrorCategory::kConfig, source,
                "field '" + abbreviated(field) + "' holds a regular expression of " + std::to_string(pattern.size()) + " bytes, more than the limit of " +
                    std::to_string(limits::kMaxRegexBytes));
  RE2::Options options;
  options.set_log_errors(false);  // the error is ours to report, once, on one line
  auto re = std::make_shared<const RE2>(pattern, options);
  if (!re->ok())
    throw_error(ErrorCategory::kConfig, source,
                "field '" + abbreviated(field) + "' holds a regular expression pwmerge cannot use ('" + abbreviated(pattern) + "'): " + re->error() +
                    " (backreferences and lookaround are not supported: patterns are matched in linear time)");
  Pattern p;
  p.text_ = pattern;
  p.re_ = std::move(re);
  return p;
}

bool Pattern::full_match(std::string_view subject) const { return RE2::FullMatch(re2::StringPiece(subject.data(), subject.size()), *re_); }

std::optional<std::string> Pattern::prefix_capture(std::string_view subject) const {
  re2::StringPiece input(subject.data(), subject.size());
  std::string group;
  if (re_->NumberOfCapturingGroups() < 1 || !RE2::Consume(&input, *re_, &group)) return std::nullopt;
  return group;
}

}  // namespace pwmerge

// pwmerge/formats/pattern.h — regular expressions from files and flags, matched in linear time.
//
// Every pattern that comes from an adapter config (target_modules, exclude_modules,
// rank_pattern, alpha_pattern, layers_pattern) or a flag (route --layers) is compiled by RE2,
// whose matching time is linear in the subject whatever the pattern: no backtracking blow-up
// (`([a-z_0-9.]+)+Q`), no recursion to overflow the stack. The syntax is Python's `re` (and
// ECMAScript's) less backreferences and lookaround, which RE2 cannot express; such a pattern is
// a clear error rather than a slow one.
//
// Contract
//  * Pattern::compile() throws kConfig naming `source` and `field` (and RE2's reason) for an
//    invalid or unsupported pattern, or one longer than limits::kMaxRegexBytes.
//  * full_match(): the whole subject matches (Python re.fullmatch).
//  * prefix_capture(): the pattern matches at the start of the subject (Python re.match) and
//    its first group is returned.
//  * A Pattern is cheap to copy (the compiled program is shared) and safe to use from several
//    threads at once.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <string_view>

namespace re2 {
class RE2;
}

namespace pwmerge {

class Pattern {
 public:
  static Pattern compile(const std::string& pattern, const std::string& source, const std::string& field);
  bool full_match(std::string_view subject) const;
  std::optional<std::string> prefix_capture(std::string_view subject) const;
  const std::string& text() const { return text_; }

 private:
  Pattern() = default;
  std::string text_;
  std::shared_ptr<const re2::RE2> re_;
};

}  // namespace pwmerge

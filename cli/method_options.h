// CLI faces of the method registry (pwmerge/methods.h): flag help generated from a parameter's
// description, --method help from the summaries, library messages with flags put in place of
// parameter names.
#pragma once

#include <string>
#include <string_view>

namespace pwmerge::cli {

// The parameter's help with its valid range: "ties: fraction of entries kept per expert, in (0, 1]".
std::string parameter_help(std::string_view parameter);
// "default 0.2 (ties, magnitude-prune), 0.7 (dare, dare-ties), none: must be given (breadcrumbs)"
// over the methods `command` runs that take the parameter; "" when none takes it.
std::string default_help(std::string_view parameter, std::string_view command);
// "wa: weighted average ...; ta: ..." over the methods `command` runs.
std::string method_help(std::string_view command);
// A library message that begins with a registry parameter's name ("density = 1.5: ...") with
// its flag in its place ("--density = 1.5: ..."); other messages unchanged.
std::string with_flag_names(const std::string& message);

}  // namespace pwmerge::cli

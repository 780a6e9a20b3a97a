// pwmerge methods — every merge method with its parameters, defaults and references, from the
// registry (pwmerge/methods.h); method_options.h's helpers are the registry's other CLI faces.
#include "commands.h"
#include "common.h"
#include "method_options.h"

#include <pwmerge/methods.h>

#include <algorithm>
#include <cstdio>

namespace pwmerge::cli {

std::string parameter_help(std::string_view parameter) {
  const ParameterInfo* p = find_merge_parameter(parameter);
  // Prefixed with the methods that take it, unless every method of its command does.
  std::string users, command;
  std::size_t taking = 0, of_command = 0;
  for (const auto& m : merge_methods())
    if (m.takes(p->name)) {
      users += (users.empty() ? "" : ", ") + m.name;
      command = m.command;
      ++taking;
    }
  for (const auto& m : merge_methods()) of_command += m.command == command;
  std::string text = taking < of_command ? users + ": " + p->help : p->help;
  const std::string range = p->range_text();
  if (!range.empty()) text += (range.front() == '(' || range.front() == '[' ? ", in " : ", ") + range;
  return text;
}

std::string default_help(std::string_view parameter, std::string_view command) {
  std::vector<std::pair<std::string, std::string>> groups;  // default, methods; in registry order
  for (const auto& m : merge_methods()) {
    if (m.command != command || !m.takes(parameter)) continue;
    const Json d = m.default_of(parameter);
    const std::string text = d.is_null() ? "none: must be given" : d.dump();
    auto group = std::find_if(groups.begin(), groups.end(), [&](const auto& g) { return g.first == text; });
    if (group == groups.end()) groups.emplace_back(text, m.name);
    else group->second += ", " + m.name;
  }
  if (groups.empty()) return "";
  std::string out = "default ";
  for (std::size_t i = 0; i < groups.size(); ++i)
    out += (i ? ", " : "") + groups[i].first + (groups.size() > 1 ? " (" + groups[i].second + ")" : "");
  return out;
}

std::string method_help(std::string_view command) {
  std::string text;
  for (const auto& m : merge_methods())
    if (m.command == command) text += (text.empty() ? "" : "; ") + m.name + ": " + m.summary;
  return text;
}

std::string with_flag_names(const std::string& message) {
  for (const auto& p : merge_parameters()) {
    const std::size_t n = p.name.size();
    if (message.compare(0, n, p.name) == 0 && message.size() > n && (message[n] == ' ' || message[n] == '[' || message[n] == ':'))
      return p.flag() + message.substr(n);
  }
  return message;
}

Json methods_command() {
  Json list = Json::array();
  for (const auto& m : merge_methods()) list.push_back(m.to_json());
  return {{"methods", list}};
}

Command add_methods(CLI::App& app) {
  auto* cmd = app.add_subcommand("methods", "List every merge method with its parameters, defaults, valid ranges and references");
  auto json = std::make_shared<bool>(false);
  cmd->add_flag("--json", *json, "Print the list as JSON");
  return {cmd, [json] {
            if (*json) {
              std::printf("%s\n", methods_command().dump(2).c_str());
              return kExitOk;
            }
            for (const auto& m : merge_methods()) {
              std::printf("%s  (pwmerge %s%s)\n  %s\n", m.name.c_str(), m.command.c_str(),
                          m.command == "static" ? (" --method " + m.name).c_str() : "", m.summary.c_str());
              for (const auto& name : m.parameters) {
                const ParameterInfo* p = find_merge_parameter(name);
                const Json d = m.default_of(name);
                std::printf("    %-18s default %s%s\n", p->flag().c_str(), d.is_null() ? "none" : d.dump().c_str(),
                            p->range_text().empty() ? "" : ("; " + p->range_text()).c_str());
              }
              std::string needs;
              if (m.needs_calibration) needs += " calibration data (--calib)";
              if (m.needs_context) needs += " a context (--context)";
              if (!needs.empty()) std::printf("    needs%s\n", needs.c_str());
              std::printf("    spaces: ");
              for (std::size_t i = 0; i < m.spaces.size(); ++i) std::printf("%s%s", i ? ", " : "", m.spaces[i].c_str());
              std::printf("\n    reference: %s\n\n", m.reference.c_str());
            }
            return kExitOk;
          }};
}

}  // namespace pwmerge::cli

// pwmerge/methods.h — the registry: every merge method pwmerge offers, described once.
//
// The CLI's --method choices and help, `pwmerge methods [--json]`, the registry-driven tests
// and the benchmarks iterate this list; none keeps its own. A parameter is described once
// (name, type, default, valid range, help) and shared by the methods that take it; its
// library name is snake_case (`common_fraction`) and its flag the same in kebab case
// (`--common-fraction`).
//
// Contract
//  * merge_methods() is in a fixed order (the order `pwmerge methods` prints); names are
//    unique; every parameter a method lists is in merge_parameters(), and every default it
//    overrides is one it lists.
//  * A method's default for a parameter is its own override, else the parameter's; null means
//    none: the parameter must be given (MergeOptions::is_valid says so).
//  * A static nonlinear method has an operator (`apply`); its registry entry, its source file
//    and its oracle test are all that adding one takes (docs/ARCHITECTURE.md).
//  * ParameterInfo::check() returns "" for an acceptable number or the library's message
//    ("density = 1.5: must be in (0, 1]") naming the parameter, never a flag.
#pragma once

#include <pwmerge/formats/json.h>
#include <pwmerge/operators.h>

#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace pwmerge {

struct ParameterInfo {
  enum class Type { kNumber, kNumbers, kChoice, kText, kInteger };
  std::string name;
  Type type = Type::kNumber;
  Json default_value;                    // null: none (e.g. weights: all 1)
  std::optional<double> minimum, maximum;
  bool minimum_exclusive = false, maximum_exclusive = false;
  std::vector<std::string> choices;      // kChoice
  std::string help;

  std::string flag() const;              // "--common-fraction"
  std::string range_text() const;        // "(0, 1]", "> 0", "" when unbounded
  std::string check(double value) const;
  Json to_json() const;
};

struct MethodInfo {
  std::string name;
  std::string summary;                   // one line
  std::string command;                   // the pwmerge subcommand that runs it: static or route
  std::vector<std::string> parameters;   // names in merge_parameters()
  std::vector<std::string> spaces;       // merge spaces it runs in: core, weight
  bool linear = false;                   // exact in every space, written as stacked factors
  bool needs_calibration = false;
  bool needs_context = false;
  bool needs_base = false;               // the dense base weights (slerp): make_static_merge needs the checkpoint
  bool random = false;
  std::string reference;                 // paper and official code
  std::optional<MergeMethod> method;     // none for the routed context-guided merge
  MatrixOperator apply = nullptr;        // the operator of a static nonlinear method
  // In Core Space the operator takes the cores from their factors alone (OperatorInput::tensors
  // empty, factors set), forming each when it needs it, so the K cores are never held at once.
  bool cores_from_factors = false;
  std::vector<std::pair<std::string, Json>> defaults;  // this method's own defaults (null: none)
  // Constraints across parameters or on the bank, on resolved options: "" or the message.
  std::string (*check)(const MergeOptions& resolved, std::size_t expert_count) = nullptr;

  bool takes(std::string_view parameter) const;
  Json default_of(std::string_view parameter) const;
  Json to_json() const;                  // parameters expanded from merge_parameters(), with this method's defaults
};

const std::vector<ParameterInfo>& merge_parameters();
const std::vector<MethodInfo>& merge_methods();
const ParameterInfo* find_merge_parameter(std::string_view name);
const MethodInfo* find_merge_method(std::string_view name);
const MethodInfo& method_info(MergeMethod method);
// The names of the methods `command` runs, in registry order.
std::vector<std::string> merge_method_names(std::string_view command);

}  // namespace pwmerge

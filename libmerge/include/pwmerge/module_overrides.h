// pwmerge/module_overrides.h — per-module parameters (mergekit's tensor filters).
//
// A merge with overrides: the first override whose pattern fully matches a module's name (RE2,
// formats/pattern.h) merges that module with its own Merge (the same method, some parameters
// changed); every other module goes to the default Merge. Each module's diagnostics record the
// override it used ("override": its index), and record() adds
// "overrides": [{"modules": PATTERN, <the parameters it sets>}] to the default's record.
#pragma once

#include <pwmerge/formats/pattern.h>
#include <pwmerge/merge.h>

#include <memory>
#include <vector>

namespace pwmerge {

struct ModuleOverride {
  Pattern modules;
  Json parameters;              // the parameters the override sets, as recorded
  std::unique_ptr<Merge> merge; // the merge of the modules it matches
};

std::unique_ptr<Merge> make_overridden_merge(std::unique_ptr<Merge> default_merge, std::vector<ModuleOverride> overrides);

}  // namespace pwmerge

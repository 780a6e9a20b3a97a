// Python keyword arguments as the CLI's option structs, so that pwmerge.static(**params) and
// `pwmerge static --flag value` name the same options and reach the same checks.
#pragma once

#include "commands.h"

#include <pybind11/pybind11.h>

namespace pwmerge::python {

// experts: a folder of expert folders (str), a list of folders, or {name: folder}.
void set_experts(cli::BankArgs& bank, const pybind11::handle& experts);

// Merge parameters: lambda (or lambda_), space, weights, seed, calib and the registry's
// parameters (pwmerge.methods()); with `output` also dtype, threads, out_rank, force,
// hash_cache, interface and allow_interface_changes. UsageError for any other keyword.
void set_static_options(cli::StaticArgs& args, const pybind11::kwargs& params, bool output);

}  // namespace pwmerge::python

// pwmerge's errors as Python exceptions: pwmerge.Error and one subclass per category
// (pwmerge/errors.py), carrying the C++ error's path, tensor, offset and detail.
#pragma once

#include <pybind11/pybind11.h>

#include <string>

namespace pwmerge::python {

// Installs the translator for pwmerge::Error and cli::UsageError.
void register_errors(pybind11::module_& m);

// A usage problem found by the bindings themselves (an unknown keyword, a wrong type).
[[noreturn]] void throw_usage(const std::string& message);

}  // namespace pwmerge::python

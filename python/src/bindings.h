// The parts of the _pwmerge module, each registered by module.cpp.
#pragma once

#include <pybind11/pybind11.h>

namespace pwmerge::python {

void bind_commands(pybind11::module_& m);  // inspect, methods, verify, static, run
void bind_routing(pybind11::module_& m);   // Bank, Router, Decision

}  // namespace pwmerge::python

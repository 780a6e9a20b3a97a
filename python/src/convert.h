// JSON documents (pwmerge's reports, registry records) as Python objects and back.
#pragma once

#include <pwmerge/formats/json.h>

#include <pybind11/pybind11.h>

namespace pwmerge::python {

// dict (keys in the document's order), list, str, int, float, bool, None.
pybind11::object to_python(const Json& value);
// The inverse for what JSON can hold; `what` names the argument in a UsageError for anything else.
Json to_json(const pybind11::handle& value, const std::string& what);

}  // namespace pwmerge::python

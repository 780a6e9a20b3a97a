#include "errors.h"

#include "common.h"  // cli::UsageError

#include <pwmerge/error.h>

namespace pwmerge::python {
namespace py = pybind11;
namespace {

void raise(const char* category, const std::string& message, const std::string& path, const std::string& tensor, py::object offset,
           const std::string& detail) {
  const py::object errors = py::module_::import("pwmerge.errors");
  const py::object type = errors.attr("error_type")(category);
  const py::object error = type(message, category, path, tensor, offset, detail);
  PyErr_SetObject(type.ptr(), error.ptr());
}

}  // namespace

void register_errors(py::module_&) {
  py::register_exception_translator([](std::exception_ptr thrown) {
    try {
      if (thrown) std::rethrow_exception(thrown);
    } catch (const Error& e) {
      raise(category_name(e.category()), e.what(), e.path(), e.tensor(),
            e.offset() == Error::kNoOffset ? py::none() : py::object(py::int_(e.offset())), e.detail());
    } catch (const cli::UsageError& e) {
      raise("usage", e.what(), "", "", py::none(), e.what());
    }
  });
}

void throw_usage(const std::string& message) { throw cli::UsageError(message); }

}  // namespace pwmerge::python

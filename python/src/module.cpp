// _pwmerge: the compiled half of `import pwmerge` (pwmerge/__init__.py re-exports it).
#include "bindings.h"
#include "common.h"
#include "errors.h"

#include <pwmerge/version.h>

namespace py = pybind11;

PYBIND11_MODULE(_pwmerge, m) {
  m.doc() = "pwmerge: merge banks of LoRA experts into one deployable policy, keeping the action interface frozen";
  m.attr("__version__") = pwmerge::kVersion;
  m.attr("git_commit") = pwmerge::kGitCommit;
  // A library prints no progress unless asked (the CLI's lines go to stderr).
  pwmerge::cli::set_logging(false);
  m.def("set_logging", &pwmerge::cli::set_logging, py::arg("enabled"),
        "Print pwmerge's progress lines (what the command line prints on stderr) during long calls.");
  pwmerge::python::register_errors(m);
  pwmerge::python::bind_commands(m);
  pwmerge::python::bind_routing(m);
}

#include "calls.h"

namespace pwmerge::python {
namespace py = pybind11;
namespace {

extern "C" void on_sigint(int) { request_cancel(); }

bool on_main_thread() {
  const py::object threading = py::module_::import("threading");
  return threading.attr("current_thread")().is(threading.attr("main_thread")());
}

}  // namespace

InterruptScope::InterruptScope() {
  clear_cancel_request();
  // Only the main thread receives Python's SIGINT; elsewhere the call runs to its end.
  if (!on_main_thread()) return;
  struct sigaction action {};
  action.sa_handler = on_sigint;
  sigemptyset(&action.sa_mask);
  installed_ = ::sigaction(SIGINT, &action, &previous_) == 0;
}

InterruptScope::~InterruptScope() {
  if (installed_) ::sigaction(SIGINT, &previous_, nullptr);
}

}  // namespace pwmerge::python

// How the bindings run pwmerge's long operations: without the GIL, with Ctrl-C stopping them.
//
// Contract
//  * long_call(work) releases the GIL around work() (other Python threads run meanwhile) and,
//    on the main thread, routes SIGINT to pwmerge's cancellation request, restoring Python's
//    handler afterwards. An interrupted call raises KeyboardInterrupt once the library has
//    unwound, so staged outputs are removed and the destination is as it was.
//  * An interrupt that arrives after the last check lets the call finish and is delivered to
//    Python as an ordinary Ctrl-C when it returns.
#pragma once

#include <pwmerge/cancel.h>

#include <pybind11/pybind11.h>

#include <csignal>
#include <utility>

namespace pwmerge::python {

class InterruptScope {
 public:
  InterruptScope();  // GIL held
  ~InterruptScope();
  InterruptScope(const InterruptScope&) = delete;
  InterruptScope& operator=(const InterruptScope&) = delete;
  bool interrupted() const { return cancel_requested(); }

 private:
  bool installed_ = false;
  struct sigaction previous_ {};
};

template <typename F>
auto long_call(F&& work) {
  InterruptScope scope;
  try {
    auto result = [&] {
      pybind11::gil_scoped_release unlocked;
      return work();
    }();
    if (scope.interrupted()) PyErr_SetInterrupt();
    return result;
  } catch (const pybind11::error_already_set&) {
    throw;
  } catch (...) {
    if (!scope.interrupted()) throw;
    PyErr_SetNone(PyExc_KeyboardInterrupt);
    throw pybind11::error_already_set();
  }
}

}  // namespace pwmerge::python

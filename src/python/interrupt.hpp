// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Ctrl-C in the bindings' long calls, shared by the binding files.

#include <csignal>

#include <nanobind/nanobind.h>

#include "viscera/step.hpp"

namespace viscera::python {

namespace nb = nanobind;

// -- interrupts: Ctrl-C reaches a long call through its callback, which runs under the engine's
// locks: it only looks whether SIGINT arrived (PyOS_InterruptOccurred runs no Python code: a signal
// handler or the garbage collector could call back into the engine, whose locks are not recursive),
// trips it again and stops the call; the handler runs once the call has unwound, without any lock.

inline InterruptCallback python_interrupt() {
  return [] {
    nb::gil_scoped_acquire gil;
    if (!PyOS_InterruptOccurred()) return false;
    PyErr_SetInterruptEx(SIGINT);
    return true;
  };
}

// after a call stopped by Interrupted (the GIL held, no engine lock): the signal handlers run; the
// default one raises KeyboardInterrupt, and so does this if a handler of the user's raised nothing
[[noreturn]] inline void raise_interrupt() {
  if (PyErr_CheckSignals() == 0) PyErr_SetString(PyExc_KeyboardInterrupt, "interrupted");
  throw nb::python_error();
}

// runs f without the GIL (it takes engine locks), with Ctrl-C handled as above
template <class F>
auto interruptible(F f) {
  bool interrupted = false;
  decltype(f()) result{};
  {
    nb::gil_scoped_release release;
    try {
      result = f();
    } catch (const Interrupted&) {
      interrupted = true;
    }
  }
  if (interrupted) raise_interrupt();
  return result;
}

}  // namespace viscera::python

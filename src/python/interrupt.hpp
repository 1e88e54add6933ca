// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Ctrl-C in the bindings' long calls, shared by the binding files.

#include <atomic>
#include <csignal>

#include <nanobind/nanobind.h>

#include "gil.hpp"
#include "viscera/interrupt.hpp"

namespace viscera::python {

namespace nb = nanobind;

// -- interrupts: Ctrl-C reaches a long call through its callback, which runs under the engine's
// locks. It takes no GIL there: it reads a flag that a SIGINT handler of ours sets before it calls
// Python's (which trips the interpreter's flag as before). A KeyboardInterrupt that Python makes
// without a signal (_thread.interrupt_main()) sets no flag: it is raised when the call ends. Taking the GIL
// under an engine lock could deadlock with a thread that holds the GIL while it waits for that lock
// (or for a writer queued behind it); looking at Python's own flag needs the GIL. The Python-level
// handler runs once the call has unwound, without any lock, as Python runs handlers: in the main
// thread, so only calls from the main thread are interrupted.

namespace detail {

inline std::atomic<bool> sigint_seen{false};
inline void (*python_handler)(int) = nullptr;  // Python's C-level handler, as found at the module's import
inline unsigned long main_thread = 0;         // the thread Python runs its signal handlers in

inline void on_sigint(int sig) {
  sigint_seen.store(true, std::memory_order_relaxed);
  python_handler(sig);  // (async-signal-safe: it trips the interpreter's flags)
}

// (the GIL held) puts ours in front of Python's handler, if that is the one there: signal.signal()
// reinstalls Python's, so each call looks again. Over any other (SIG_DFL, SIG_IGN, or a handler some
// other code installed at the C level, faulthandler.register's say, which may chain to ours: calling
// it from ours recursed until the stack overflowed) ours is not installed, and Ctrl-C then reaches a
// call only if that handler chains to ours.
inline void chain_sigint() {
  if (python_handler == nullptr) return;
  struct sigaction now {};
  if (sigaction(SIGINT, nullptr, &now) != 0 || (now.sa_flags & SA_SIGINFO) || now.sa_handler != python_handler) return;
  struct sigaction ours = now;
  ours.sa_handler = on_sigint;
  sigaction(SIGINT, &ours, nullptr);
}

}  // namespace detail

// at the module's import (the GIL held): finds Python's SIGINT handler (none when the interpreter
// installs no signal handlers, or some other code's is in front: Ctrl-C then reaches no call), and
// follows os.fork() from a thread, whose child runs the handlers in the forking thread
inline void init_interrupts(nb::module_& m) {
  const nb::module_ signal = nb::module_::import_("signal");
  const nb::object python = signal.attr("getsignal")(static_cast<int>(SIGINT));
  const bool python_catches = !python.is_none() && !python.equal(signal.attr("SIG_DFL")) && !python.equal(signal.attr("SIG_IGN"));
  struct sigaction now {};
  if (python_catches && sigaction(SIGINT, nullptr, &now) == 0 && !(now.sa_flags & SA_SIGINFO) &&
      now.sa_handler != SIG_DFL && now.sa_handler != SIG_IGN)
    detail::python_handler = now.sa_handler;
  detail::main_thread = nb::cast<unsigned long>(nb::module_::import_("threading").attr("main_thread")().attr("ident"));
  m.def("_after_fork_in_child", [] { detail::main_thread = PyThread_get_thread_ident(); });
  nb::module_::import_("os").attr("register_at_fork")(nb::arg("after_in_child") = m.attr("_after_fork_in_child"));
}

// (the GIL held, at the call's start) the callback of a call from the main thread, empty elsewhere.
// Signals already pending are handled first (a KeyboardInterrupt is raised before the call starts),
// after ours is in front: a signal that comes in between is seen one way or the other.
inline InterruptCallback python_interrupt() {
  if (PyThread_get_thread_ident() != detail::main_thread) return {};
  detail::sigint_seen.store(false, std::memory_order_relaxed);
  detail::chain_sigint();
  if (PyErr_CheckSignals() != 0) throw nb::python_error();
  return [] { return detail::sigint_seen.load(std::memory_order_relaxed); };
}

// after a call stopped by its callback (the GIL held, no engine lock): the signal handlers run; the
// default one raises KeyboardInterrupt, and so does this if a handler of the user's raised nothing
// (a Ctrl-C ends the call, whatever the handler)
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
    python::ReleaseGil release;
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

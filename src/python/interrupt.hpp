// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Ctrl-C in the bindings' long calls, shared by the binding files.

#include <atomic>
#include <csignal>

#include <nanobind/nanobind.h>

#include "viscera/interrupt.hpp"

namespace viscera::python {

namespace nb = nanobind;

// -- interrupts: Ctrl-C reaches a long call through its callback, which runs under the engine's
// locks. It takes no GIL there: it reads a flag that a SIGINT handler of ours sets before it calls
// the handler it replaced (Python's, which trips the interpreter's flag as before). Taking the GIL
// under an engine lock could deadlock with a thread that holds the GIL while it waits for that lock
// (or for a writer queued behind it); looking at Python's own flag needs the GIL. The Python-level
// handler runs once the call has unwound, without any lock, as Python runs handlers: in the main
// thread, so only calls from the main thread are interrupted.

namespace detail {

inline std::atomic<bool> sigint_seen{false};
inline struct sigaction chained {};  // the handler ours replaced (written under the GIL, ours not installed)
inline unsigned long main_thread = 0;  // threading.main_thread().ident, at the module's import

inline void on_sigint(int sig, siginfo_t* info, void* context) {
  sigint_seen.store(true, std::memory_order_relaxed);
  if (chained.sa_flags & SA_SIGINFO)
    chained.sa_sigaction(sig, info, context);
  else if (chained.sa_handler != SIG_DFL && chained.sa_handler != SIG_IGN)
    chained.sa_handler(sig);
}

// (the GIL held) puts ours in front of the handler that is there, unless it is already or the
// process does not catch SIGINT (SIG_DFL, SIG_IGN: no Ctrl-C to see). signal.signal() replaces it,
// so each call looks again.
inline bool chain_sigint() {
  struct sigaction now {};
  if (sigaction(SIGINT, nullptr, &now) != 0) return false;
  if ((now.sa_flags & SA_SIGINFO) && now.sa_sigaction == on_sigint) return true;
  if (!(now.sa_flags & SA_SIGINFO) && (now.sa_handler == SIG_DFL || now.sa_handler == SIG_IGN)) return false;
  chained = now;
  struct sigaction ours = now;
  ours.sa_flags |= SA_SIGINFO;
  ours.sa_sigaction = on_sigint;
  return sigaction(SIGINT, &ours, nullptr) == 0;
}

}  // namespace detail

// at the module's import
inline void init_interrupts() {
  detail::main_thread = nb::cast<unsigned long>(nb::module_::import_("threading").attr("main_thread")().attr("ident"));
}

// (the GIL held, at the call's start) the callback of a call from the main thread, empty elsewhere.
// Signals already pending are handled first (a KeyboardInterrupt is raised before the call starts).
inline InterruptCallback python_interrupt() {
  if (PyThread_get_thread_ident() != detail::main_thread) return {};
  if (PyErr_CheckSignals() != 0) throw nb::python_error();
  if (!detail::chain_sigint()) return {};
  detail::sigint_seen.store(false, std::memory_order_relaxed);
  return [] { return detail::sigint_seen.load(std::memory_order_relaxed); };
}

// after a call stopped by its callback (the GIL held, no engine lock): the signal handlers run; the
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

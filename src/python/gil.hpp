// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The GIL's release and acquisition in the bindings. Python before 3.14 ends a thread that takes the GIL
// back while the interpreter finalizes (a daemon thread in an engine call when the program exits) with
// pthread_exit, whose forced unwinding through the bindings' C++ frames aborted the process ("terminate
// called without an active exception", exit status 134, every time a daemon thread stepped at exit).
// These guards let such a thread wait for the process's end instead, as Python 3.14 does: an atexit
// handler (on_exit) makes every thread that comes back from an engine call wait, before the interpreter
// starts to finalize, and lets those already on their way back get the GIL first.

#include <atomic>
#include <chrono>
#include <thread>

#include <Python.h>

namespace viscera::python {

// Set by an atexit handler of the module (before the interpreter sets its finalizing flag): a thread
// that comes back from an engine call after it waits for the process to end. `restoring` counts the
// threads between that test and having the GIL back; the handler lets the GIL go until none is left.
inline std::atomic<bool> exiting{false};
inline std::atomic<int> restoring{0};
inline std::atomic<std::thread::id> exit_thread{};  // the handler's (the interpreter's last): it goes on

inline bool must_wait() { return exiting.load() && std::this_thread::get_id() != exit_thread.load(); }

// (the interpreter is going: this thread waits for the process to end, as a daemon thread would)
[[noreturn]] inline void wait_for_exit() {
  for (;;) std::this_thread::sleep_for(std::chrono::hours(1));
}

// The atexit handler (the GIL held): from now on threads that come back wait; those on their way get the
// GIL and go on into Python, where the interpreter ends them as it ends daemon threads.
inline void on_exit() {
  exit_thread.store(std::this_thread::get_id());
  exiting.store(true);
  while (restoring.load() > 0) {
    PyThreadState* state = PyEval_SaveThread();
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
    PyEval_RestoreThread(state);
  }
}

// nanobind::gil_scoped_release, but for a thread that would take the GIL back during finalization
class ReleaseGil {
 public:
  ReleaseGil() : state_(PyEval_SaveThread()) {}
  ~ReleaseGil() {
    restoring.fetch_add(1);
    if (must_wait()) {
      restoring.fetch_sub(1);
      wait_for_exit();
    }
    PyEval_RestoreThread(state_);
    restoring.fetch_sub(1);
  }
  ReleaseGil(const ReleaseGil&) = delete;
  ReleaseGil& operator=(const ReleaseGil&) = delete;

 private:
  PyThreadState* state_;
};

// nanobind::gil_scoped_acquire, likewise
class AcquireGil {
 public:
  AcquireGil() {
    restoring.fetch_add(1);
    if (must_wait()) {
      restoring.fetch_sub(1);
      wait_for_exit();
    }
    state_ = PyGILState_Ensure();
    restoring.fetch_sub(1);
  }
  ~AcquireGil() { PyGILState_Release(state_); }
  AcquireGil(const AcquireGil&) = delete;
  AcquireGil& operator=(const AcquireGil&) = delete;

 private:
  PyGILState_STATE state_;
};

}  // namespace viscera::python

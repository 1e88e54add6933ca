// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Stopping a long call from outside (Ctrl-C): the callback a long call polls, and the exception of
// the calls that stop by throwing (step, simulate, solve_static, the contact loop). A Multiresolution
// call polls it through its Budget and stops as a spent budget does (OperationStats::interrupted).

#include <functional>
#include <stdexcept>

namespace viscera {

// A long call stopped because its `interrupted` callback returned true. The state is as after the
// last whole step (or, for solve_static, the last accepted Newton iterate).
class Interrupted : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Polled about every 50 ms of a long call, under the call's locks: it must not call the engine, nor
// wait for anything another thread may hold while it waits for those locks (the Python bindings'
// callback reads an atomic flag). Returns true to stop the call. Empty: never interrupted.
using InterruptCallback = std::function<bool()>;

}  // namespace viscera

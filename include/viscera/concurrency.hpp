// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The thread-safety contract's machinery: the lock of a model, the lock of a state, and the
// topology id that binds them.
//
// The engine's calls take these locks themselves (see the README's "Threads" section):
//   step, energy, solve_static, reset, simulate, copy_state, validate(model): the model's lock shared,
//                                                                            the state's lock exclusive
//   change_mesh:                                                            both exclusive
// A model's lock prefers writers: a waiting change_mesh stops new readers from entering, so that
// threads that step without pause cannot starve it. A state's lock serves its callers in the order they
// came, for the same reason: a long call that holds it (a refinement thread's relaxation) can let a
// waiting step in between and be sure to get it back next. Locks are always taken model first, then state;
// neither is recursive. The one call back into user code under a lock is an `interrupted` callback
// (step.hpp): it must not call the engine.
// Copies of a model or a state get fresh, unlocked locks.

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <mutex>

namespace viscera {

// A topology id, unique across every model of the process: a state sized for a topology carries its
// id, and a call refuses a state whose id is not its model's. Readable from any thread.
class TopologyId {
 public:
  TopologyId() = default;
  explicit TopologyId(std::uint64_t value) : value_(value) {}
  TopologyId(const TopologyId& other) : value_(other.get()) {}
  TopologyId& operator=(const TopologyId& other) {
    value_.store(other.get(), std::memory_order_release);
    return *this;
  }
  std::uint64_t get() const { return value_.load(std::memory_order_acquire); }
  operator std::uint64_t() const { return get(); }

  // A fresh id, never handed out before in this process.
  static TopologyId next();

 private:
  std::atomic<std::uint64_t> value_{0};
};

// A readers-writer lock that prefers writers (a mutex and a condition variable).
class ModelLock {
 public:
  ModelLock() = default;
  ModelLock(const ModelLock&) {}
  ModelLock& operator=(const ModelLock&) { return *this; }

  void lock_shared() {
    std::unique_lock<std::mutex> guard(mutex_);
    changed_.wait(guard, [this] { return !writing_ && waiting_writers_ == 0; });
    ++readers_;
  }
  void unlock_shared() {
    std::lock_guard<std::mutex> guard(mutex_);
    if (--readers_ == 0 && waiting_writers_ > 0) changed_.notify_all();
  }
  void lock() {
    std::unique_lock<std::mutex> guard(mutex_);
    ++waiting_writers_;
    changed_.wait(guard, [this] { return !writing_ && readers_ == 0; });
    --waiting_writers_;
    writing_ = true;
  }
  void unlock() {
    std::lock_guard<std::mutex> guard(mutex_);
    writing_ = false;
    changed_.notify_all();
  }

 private:
  std::mutex mutex_;
  std::condition_variable changed_;
  int readers_ = 0;
  int waiting_writers_ = 0;
  bool writing_ = false;
};

// The lock of a state: one call at a time, in the order the calls came (a ticket lock; a waiting
// thread sleeps on a futex, through C++20's atomic wait). A thread that steps without pause cannot
// take it back ahead of one that waits: a std::mutex would let it, and starve the other thread.
class StateLock {
 public:
  StateLock() = default;
  StateLock(const StateLock&) {}
  StateLock& operator=(const StateLock&) { return *this; }
  void lock() {
    const std::uint32_t ticket = next_.fetch_add(1, std::memory_order_relaxed);
    for (std::uint32_t now = serving_.load(std::memory_order_acquire); now != ticket;
         now = serving_.load(std::memory_order_acquire))
      serving_.wait(now, std::memory_order_acquire);
  }
  void unlock() {
    serving_.fetch_add(1, std::memory_order_release);
    serving_.notify_all();  // (a waiter's ticket may be any: all wake, the one served goes on)
  }
  // Takes it if nobody holds it and nobody waits (may fail spuriously, as std::mutex's may).
  bool try_lock() {
    const std::uint32_t now = serving_.load(std::memory_order_acquire);
    std::uint32_t expected = now;
    return next_.compare_exchange_strong(expected, now + 1, std::memory_order_acquire, std::memory_order_relaxed);
  }
  // For the thread that holds it: whether another thread waits for it.
  bool contended() const {
    return next_.load(std::memory_order_relaxed) - serving_.load(std::memory_order_relaxed) > 1;
  }

 private:
  std::atomic<std::uint32_t> next_{0};     // the next ticket handed out
  std::atomic<std::uint32_t> serving_{0};  // the ticket that holds the lock (or may take it)
};

}  // namespace viscera

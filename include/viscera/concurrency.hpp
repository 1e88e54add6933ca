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
// threads that step without pause cannot starve it. A state's lock lets a long call that holds it (a
// refinement thread's relaxation) yield to a waiting step and be sure to get it back next, for the same
// reason. Locks are always taken model first, then state;
// neither is recursive. The one call back into user code under a lock is an `interrupted` callback
// (step.hpp): it must not call the engine.
// Copies of a model or a state get fresh, unlocked locks.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <stdexcept>
#include <thread>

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
  // a moved-from model or state has no topology (0, which no model has): its empty arrays are
  // refused, never taken for those of the topology it had
  TopologyId(TopologyId&& other) noexcept : value_(other.value_.exchange(0, std::memory_order_acq_rel)) {}
  TopologyId& operator=(TopologyId&& other) noexcept {
    if (this != &other) value_.store(other.value_.exchange(0, std::memory_order_acq_rel), std::memory_order_release);
    return *this;
  }
  std::uint64_t get() const { return value_.load(std::memory_order_acquire); }
  operator std::uint64_t() const { return get(); }

  // A fresh id, never handed out before in this process.
  static TopologyId next();

 private:
  std::atomic<std::uint64_t> value_{0};
};

namespace detail {
// Called before a thread takes one of the engine's locks (a model's, a state's, a Multiresolution's, an
// Interaction's, a ToolRefinement's), where set. The Python module sets it to a check that the thread
// does not hold the GIL: one that waits for a lock with it stops every Python thread, and deadlocks with
// a call that takes the GIL under that lock (a Python callback). Set once, before any lock is taken.
inline std::atomic<void (*)()> before_lock{nullptr};
inline void on_lock() {
  if (auto* hook = before_lock.load(std::memory_order_relaxed)) hook();
}

// The model locks this thread holds shared. A second shared hold by the thread that has one deadlocks as
// soon as a writer comes between the two (the writer waits for the first, the second for the writer), and
// only then: ModelLock refuses it at once, with std::logic_error, so that a test finds the fault without
// the race. (An internal error: no call of the engine takes a model's lock twice.)
void refuse_if_held_shared(const void* lock);  // std::logic_error if this thread holds `lock` shared
void enter_shared(const void* lock);           // (refuse_if_held_shared, then records it)
void leave_shared(const void* lock) noexcept;
}  // namespace detail

// A readers-writer lock that prefers writers (a mutex and a condition variable).
class ModelLock {
 public:
  ModelLock() = default;
  ModelLock(const ModelLock&) {}
  ModelLock& operator=(const ModelLock&) { return *this; }

  void lock_shared() {
    detail::on_lock();
    refuse_if_writing();
    detail::enter_shared(this);
    std::unique_lock<std::mutex> guard(mutex_);
    changed_.wait(guard, [this] { return !writing_ && waiting_writers_ == 0; });
    ++readers_;
  }
  void unlock_shared() {
    detail::leave_shared(this);
    std::lock_guard<std::mutex> guard(mutex_);
    if (--readers_ == 0 && waiting_writers_ > 0) changed_.notify_all();
  }
  void lock() {
    detail::on_lock();
    refuse_if_writing();
    detail::refuse_if_held_shared(this);  // (it would wait for itself)
    std::unique_lock<std::mutex> guard(mutex_);
    ++waiting_writers_;
    changed_.wait(guard, [this] { return !writing_ && readers_ == 0; });
    --waiting_writers_;
    writing_ = true;
    writer_.store(std::this_thread::get_id(), std::memory_order_relaxed);
  }
  void unlock() {
    writer_.store(std::thread::id{}, std::memory_order_relaxed);
    std::lock_guard<std::mutex> guard(mutex_);
    writing_ = false;
    changed_.notify_all();
  }
  // Exclusive to shared, with no writer in between (a change's last part reads the model it made, and
  // lets stepping threads in). A writer that waits stays ahead of new readers.
  void downgrade() {
    writer_.store(std::thread::id{}, std::memory_order_relaxed);
    detail::enter_shared(this);
    std::lock_guard<std::mutex> guard(mutex_);
    writing_ = false;
    ++readers_;
    changed_.notify_all();
  }
  // Whether a writer waits (for a reader that holds the lock long: a waiting writer keeps every new
  // reader out, so it should let go). A snapshot, from any thread.
  bool writer_waiting() const { return waiting_writers_.load(std::memory_order_relaxed) > 0; }

 private:
  // a thread that holds it exclusively and takes it again waits for itself: refused (std::logic_error)
  void refuse_if_writing() const {
    if (writer_.load(std::memory_order_relaxed) == std::this_thread::get_id())
      throw std::logic_error(
          "internal error: a thread took a model's lock while it held it exclusively (it would wait for itself)");
  }
  std::atomic<std::thread::id> writer_{};  // the thread that holds it exclusively (none: id{})
  std::mutex mutex_;
  std::condition_variable changed_;
  int readers_ = 0;
  std::atomic<int> waiting_writers_{0};  // (written under mutex_)
  bool writing_ = false;
};

// The lock of a state: one call at a time. Steps and reads take it as a std::mutex (whoever runs takes
// it); the calls of a refinement thread (apply_change, relax_vertices, renumber, a Multiresolution's)
// take it ahead of them (lock_ahead), so that threads that step without pause cannot starve them, and
// one that holds it long (the batch relaxation) lets the others in now and then with yield(): a thread
// that waits gets it, and the yielding call takes it back right after, ahead of any that comes later.
// (A strict first-come order for all made every hand-over wait for a sleeping thread to wake, and
// threads that step without pause on a loaded machine several times slower.)
class StateLock {
 public:
  StateLock() = default;
  StateLock(const StateLock&) {}
  StateLock& operator=(const StateLock&) { return *this; }
  void lock() {
    detail::on_lock();
    waiting_.fetch_add(1);
    for (int ahead = ahead_.load(); ahead > 0; ahead = ahead_.load()) ahead_.wait(ahead);
    mutex_.lock();
    waiting_.fetch_sub(1);
    taken();
  }
  void unlock() { mutex_.unlock(); }
  bool try_lock() {
    if (ahead_.load() > 0 || !mutex_.try_lock()) return false;
    taken();
    return true;
  }
  // lock() ahead of every thread that has not begun to wait yet (they wait for this one)
  void lock_ahead() {
    detail::on_lock();
    ahead_.fetch_add(1);
    mutex_.lock();
    if (ahead_.fetch_sub(1) == 1) ahead_.notify_all();
  }
  // For the thread that holds it: if another thread waits, lets it go until one has had it, then takes
  // it back ahead of later threads. Returns whether it let go; `hand_over` (if given) gets how long the
  // waiting thread took to take it [us] (it wakes up; on a machine with more busy threads than cores
  // it may wait to be scheduled).
  bool yield(double* hand_over = nullptr) {
    if (waiting_.load() == 0) return false;
    const auto start = std::chrono::steady_clock::now();
    const std::uint32_t before = taken_.load();
    mutex_.unlock();
    for (std::uint32_t now = taken_.load(); now == before; now = taken_.load()) taken_.wait(now);
    if (hand_over) *hand_over = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count();
    lock_ahead();
    return true;
  }
  // For the thread that holds it: whether another thread waits for it.
  bool contended() const { return waiting_.load() > 0; }

 private:
  void taken() {  // (for a yield() that waits for another thread to have it)
    taken_.fetch_add(1);
    taken_.notify_all();
  }
  std::mutex mutex_;
  std::atomic<int> waiting_{0};        // threads in lock() that do not hold it yet
  std::atomic<int> ahead_{0};          // threads in lock_ahead(): lock() waits for them
  std::atomic<std::uint32_t> taken_{0};  // how many times lock() or try_lock() took it
};

// A std::mutex whose lock() calls detail::on_lock first: the mutex of a Multiresolution
// or a ToolRefinement.
class Mutex {
 public:
  void lock() {
    detail::on_lock();
    mutex_.lock();
  }
  void unlock() { mutex_.unlock(); }
  bool try_lock() { return mutex_.try_lock(); }

 private:
  std::mutex mutex_;
};

// StateLock::lock_ahead, owned by a std::unique_lock
inline std::unique_lock<StateLock> lock_ahead(StateLock& lock) {
  lock.lock_ahead();
  return std::unique_lock<StateLock>(lock, std::adopt_lock);
}

}  // namespace viscera

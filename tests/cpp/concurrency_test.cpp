// SPDX-License-Identifier: GPL-3.0-or-later
// The thread-safety contract (concurrency.hpp): the engine's calls on one model and its states from
// several threads, under ThreadSanitizer in `make test-tsan`.
#include "viscera/concurrency.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <mutex>
#include <shared_mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "fixtures.hpp"
#include "viscera/meshes.hpp"
#include "viscera/step.hpp"

namespace viscera {
namespace {

StepOptions fixed_step(double dt) {
  StepOptions o;
  o.dt = dt;
  return o;
}

TEST(Concurrency, TopologyIdsAreUniqueAcrossModels) {
  const TetMesh mesh = box(2);
  const Model a = make_model(mesh, {}), b = make_model(mesh, {});
  EXPECT_NE(a.topology_id.get(), b.topology_id.get());
  State state(a);
  EXPECT_THROW(step(b, state, StepOptions{}), std::invalid_argument);  // same sizes, another model
  EXPECT_THROW(energy(b, state), std::invalid_argument);
  // a state whose arrays were resized by hand is refused too
  State resized(a);
  resized.work.spring_lengths = Buffer<double>(3);
  EXPECT_THROW(step(a, resized, StepOptions{}), std::invalid_argument);
}

// A model whose arrays a C++ caller resized by hand is refused (std::invalid_argument) before the step's kernels index them:
// the rest frames the feature springs read (isotropic_fit), a rule's array cut short, a spring array
TEST(Concurrency, AModelResizedByHandIsRefused) {
  const TetMesh mesh = box(2);
  ModelOptions options;
  options.stiffness = StiffnessRule::isotropic_fit;
  for (int broken = 0; broken < 3; ++broken) {
    Model model = make_model(mesh, options);
    if (broken == 0) model.rest_frames = Buffer<double>();
    if (broken == 1) model.feature_lengths = Buffer<double>(7);
    if (broken == 2) model.damping = Buffer<double>(2);
    State state(model);
    // (in a child process: before the check, the empty frames crashed the batched kernel)
    EXPECT_EXIT(
        {
          try {
            step(model, state, StepOptions{});
          } catch (const std::invalid_argument&) {
            std::exit(0);
          }
          std::exit(1);
        },
        ::testing::ExitedWithCode(0), "")
        << broken;
    EXPECT_THROW(validate(model), std::logic_error) << broken;
  }
  Model intact = make_model(mesh, options);
  State state(intact);
  EXPECT_NO_THROW(step(intact, state, StepOptions{}));
}

// A state's lock lets a long holder yield to a waiting thread and get it back next: beside a thread
// that takes it without pause, each yield lets that thread in (a std::mutex let go and taken again
// would mostly be taken back at once, and a refinement thread relaxing a state in slices starved on it)
// A model's lock taken shared twice by one thread deadlocks only when a change comes between the two
// holds (the Interaction and SurfaceTree constructors did it): the lock refuses it at once, so that any
// test of the path finds it. Other locks, and the same lock after its release, are taken as before.
TEST(Concurrency, AModelsLockTakenTwiceByOneThreadIsRefused) {
  ModelLock lock, other;
  {
    std::shared_lock first(lock);
    EXPECT_THROW(std::shared_lock again(lock), std::logic_error);
    EXPECT_THROW(std::unique_lock exclusive(lock), std::logic_error);  // it would wait for itself
    std::shared_lock another(other);                                    // another model's: fine
    std::thread([&] { std::shared_lock elsewhere(lock); }).join();      // another thread's: fine
  }
  { std::shared_lock again(lock); }
  {
    std::unique_lock exclusive(lock);
    lock.downgrade();
    exclusive.release();
    EXPECT_THROW(std::shared_lock again(lock), std::logic_error);
    lock.unlock_shared();
  }
  {
    std::unique_lock exclusive(lock);  // every hold released
    EXPECT_THROW(std::shared_lock again(lock), std::logic_error);  // (it waited for itself)
    EXPECT_THROW(std::unique_lock again(lock), std::logic_error);
  }
  std::shared_lock after(lock);
}

TEST(Concurrency, AStatesLockYieldsToAWaitingThreadAndGetsItBack) {
  StateLock lock;
  lock.lock();
  EXPECT_FALSE(lock.contended());
  EXPECT_FALSE(lock.yield());  // nobody waits: kept
  std::atomic<bool> stop{false};
  std::atomic<long> turns{0};
  std::thread stepper([&] {
    while (!stop) {
      lock.lock();
      ++turns;
      lock.unlock();
    }
  });
  for (int i = 0; i < 200; ++i) {
    while (!lock.contended()) std::this_thread::yield();  // the stepper waits
    const long before = turns;
    ASSERT_TRUE(lock.yield());
    EXPECT_GT(turns.load(), before) << "yield " << i << " came back before the waiting thread had the lock";
  }
  stop = true;
  lock.unlock();
  stepper.join();
  ASSERT_TRUE(lock.try_lock());
  lock.unlock();
  // two states locked together (std::scoped_lock tries one while it holds the other)
  StateLock other;
  std::vector<std::thread> pairs;
  long count = 0;
  for (int t = 0; t < 2; ++t)
    pairs.emplace_back([&, t] {
      for (int i = 0; i < 2000; ++i) {
        if (t == 0) {
          std::scoped_lock both(lock, other);
          ++count;
        } else {
          std::scoped_lock both(other, lock);
          ++count;
        }
      }
    });
  for (auto& t : pairs) t.join();
  EXPECT_EQ(count, 4000);
}

TEST(Concurrency, ConcurrentStepsOnOneStateLoseNone) {
  const TetMesh mesh = box(4);
  const Model model = make_model(mesh, test::base_fixed(mesh));
  State reference(model), shared(model);
  for (int i = 0; i < 2000; ++i) step(model, reference, fixed_step(1e-4));
  std::vector<std::thread> threads;
  for (int t = 0; t < 2; ++t)
    threads.emplace_back([&] {
      for (int i = 0; i < 1000; ++i) step(model, shared, fixed_step(1e-4));
    });
  for (auto& t : threads) t.join();
  EXPECT_EQ(shared.time, reference.time);
  EXPECT_TRUE(std::equal(shared.positions.begin(), shared.positions.end(), reference.positions.begin()));
}

TEST(Concurrency, ThreadChangesTheMeshWhileOthersStep) {
  // a mesh change waits for the steps in progress, and threads that step without pause cannot starve it
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, test::base_fixed(mesh));
  State state(model);
  State other(model);
  std::atomic<bool> done{false};
  std::atomic<int> refused{0}, other_steps{0};
  std::thread stepper([&] {
    while (!done) step(model, state, fixed_step(1e-4));
  });
  std::thread other_stepper([&] {  // its state is left behind by each change: refused, then reset
    while (!done) {
      try {
        step(model, other, fixed_step(1e-4));
        ++other_steps;
      } catch (const std::invalid_argument&) {
        ++refused;
        reset(model, other);
      }
    }
  });
  for (int k = 0; k < 20; ++k) {
    // the other state has stepped since the last change (so that a refusal must follow this one,
    // however the threads are scheduled)
    for (const int seen = other_steps.load(); other_steps.load() == seen;) std::this_thread::yield();
    test::insert_centroid(model, state, k);
  }
  done = true;
  stepper.join();
  other_stepper.join();
  EXPECT_NO_THROW(validate(model));
  EXPECT_EQ(state.n_vertices(), model.n_vertices());
  EXPECT_GT(refused.load(), 0);
}

TEST(Concurrency, StressTwoSteppersAMeshChangerAndAReader) {
  // the stress test: 10^4 operations (2 x 4000 steps, 500 mesh changes, 1500 reads), each
  // thread with its own share, invariants checked as they go and at the end
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, test::base_fixed(mesh));
  State state(model);
  std::atomic<bool> failed{false};
  std::string failure;
  std::mutex failure_mutex;
  auto fail = [&](const std::string& what) {
    std::lock_guard guard(failure_mutex);
    if (!failed.exchange(true)) failure = what;
  };
  const int base_vertices = model.n_vertices();
  auto stepper = [&] {
    for (int k = 0; k < 4000 && !failed; ++k) {
      try {
        step(model, state, fixed_step(1e-4));
      } catch (const std::exception& e) {
        fail(std::string("step: ") + e.what());
      }
    }
  };
  auto changer = [&] {
    for (int k = 0; k < 500 && !failed; ++k) {
      try {
        if (k % 2 == 0)
          test::insert_centroid(model, state, k % 40);
        else  // back to the base mesh: every vertex but the inserted (last) one copied
          change_mesh(model, state, mesh, test::copy_all(base_vertices));
      } catch (const std::exception& e) {
        fail(std::string("change_mesh: ") + e.what());
      }
    }
  };
  auto reader = [&] {
    State copy;
    for (int k = 0; k < 1500 && !failed; ++k) {
      copy_state(model, state, copy);
      const bool sized = copy.n_vertices() == base_vertices || copy.n_vertices() == base_vertices + 1;
      if (!sized || !std::all_of(copy.positions.begin(), copy.positions.end(), [](double x) { return std::isfinite(x); }))
        fail("copy_state gave an inconsistent state");
    }
  };
  std::vector<std::thread> threads;
  threads.emplace_back(stepper);
  threads.emplace_back(stepper);
  threads.emplace_back(changer);
  threads.emplace_back(reader);
  for (auto& t : threads) t.join();
  ASSERT_FALSE(failed.load()) << failure;
  EXPECT_NO_THROW(validate(model));
  EXPECT_EQ(state.n_vertices(), base_vertices);  // 500 changes: back to the base mesh
  EXPECT_NEAR(state.time, 8000 * 1e-4, 1e-9);   // no step lost
  EXPECT_NO_THROW(step(model, state, fixed_step(1e-4)));
}

}  // namespace
}  // namespace viscera

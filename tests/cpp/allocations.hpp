// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The test binary's allocation counter: step_test.cpp interposes malloc and its friends (glibc), which
// catches operator new, aligned new and Eigen's own allocations alike, and counts every call here.
// Under AddressSanitizer or ThreadSanitizer the sanitizer owns malloc: nothing is interposed, nothing
// is counted, and the tests that count skip.

#include <atomic>

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define VISCERA_COUNTS_ALLOCATIONS 0
#else
#define VISCERA_COUNTS_ALLOCATIONS 1
#endif

namespace viscera::test {

inline std::atomic<long> g_allocations{0};  // allocations so far (malloc, calloc, realloc, aligned)

}  // namespace viscera::test

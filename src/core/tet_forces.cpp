// SPDX-License-Identifier: GPL-3.0-or-later
// The step's tet forces through the batched kernels (tet_forces.hpp): the 2-lane kernel at the
// target's baseline (SSE2 on x86-64), the choice of a kernel at start-up, and the scalar tail.

#include "tet_forces.hpp"

#include "tet_terms.hpp"

#if defined(__GNUC__)
#include "tet_forces_lanes.hpp"
#endif

namespace viscera::detail {

namespace {

TetKernel choose_kernel() {
#if defined(VISCERA_AVX2_KERNEL)
  __builtin_cpu_init();  // we may run before the constructor of libgcc's CPU model
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return TetKernel::avx2;
#endif
  return TetKernel::sse2;
}

// chosen during static initialisation; a step during the static initialisation of another unit, before
// this one, reads 0: the scalar kernel
const TetKernel g_kernel = choose_kernel();

void add_scalar(const TetTermsView& m, int begin, int end, const double* x, const double* v, bool elastic, double* f) {
  for (int t = begin; t < end; ++t) add_tet_forces(m, t, x, v, elastic, f);
}

}  // namespace

const char* tet_kernel_name(TetKernel kernel) {
  switch (kernel) {
    case TetKernel::scalar: return "scalar";
    case TetKernel::sse2: return "sse2";
    case TetKernel::avx2: return "avx2";
  }
  return "?";
}

bool tet_kernel_available(TetKernel kernel) {
  switch (kernel) {
    case TetKernel::scalar:
    case TetKernel::sse2: return true;
    case TetKernel::avx2:
#if defined(VISCERA_AVX2_KERNEL)
      return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
      return false;
#endif
  }
  return false;
}

TetKernel tet_kernel() { return g_kernel; }

void add_tet_forces_sse2(const TetTermsView& m, int begin, int batches, const double* x, const double* v, bool elastic,
                         double* f) {
#if defined(__GNUC__)
  run_batches<2>(m, begin, batches, x, v, elastic, f);
#else
  add_scalar(m, begin, begin + 2 * batches, x, v, elastic, f);
#endif
}

void add_all_tet_forces(TetKernel kernel, const TetTermsView& m, const double* x, const double* v, bool elastic,
                        double* f) {
  if (!m.any() || !(elastic || v != nullptr)) return;
  int batched = 0;  // tets done by a batched kernel
  if (kernel == TetKernel::avx2 && tet_kernel_available(kernel)) {
    add_tet_forces_avx2(m, 0, m.nt / 4, x, v, elastic, f);
    batched = m.nt / 4 * 4;
  } else if (kernel != TetKernel::scalar) {
    add_tet_forces_sse2(m, 0, m.nt / 2, x, v, elastic, f);
    batched = m.nt / 2 * 2;
  }
  add_scalar(m, batched, m.nt, x, v, elastic, f);
}

void add_all_tet_forces(const TetTermsView& m, const double* x, const double* v, bool elastic, double* f) {
  add_all_tet_forces(g_kernel, m, x, v, elastic, f);
}

}  // namespace viscera::detail

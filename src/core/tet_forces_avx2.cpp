// SPDX-License-Identifier: GPL-3.0-or-later
// The 4-lane kernel of the step's tet forces (tet_forces.hpp), compiled with -mavx2 -mfma (set for this
// file alone in CMakeLists.txt, where VISCERA_AVX2_KERNEL is defined) and run only where the processor
// has both (tet_forces.cpp checks at start-up). So this unit includes nothing with inline code of
// external linkage and has no static initialisation: none of its code may run elsewhere (see
// tet_forces_lanes.hpp).

#include "tet_forces.hpp"

#if defined(VISCERA_AVX2_KERNEL)

#if !defined(__AVX2__) || !defined(__FMA__)
#error "tet_forces_avx2.cpp is compiled with -mavx2 -mfma where VISCERA_AVX2_KERNEL is defined"
#endif

#include "tet_forces_lanes.hpp"

namespace viscera::detail {

void add_tet_forces_avx2(const TetTermsView& m, int begin, int batches, const double* x, const double* v, bool elastic,
                         double* f) {
  run_batches<4>(m, begin, batches, x, v, elastic, f);
}

}  // namespace viscera::detail

#else

namespace viscera::detail {

// not compiled in: never chosen (tet_kernel_available), but the 2-lane kernel if called
void add_tet_forces_avx2(const TetTermsView& m, int begin, int batches, const double* x, const double* v, bool elastic,
                         double* f) {
  add_tet_forces_sse2(m, begin, 2 * batches, x, v, elastic, f);
}

}  // namespace viscera::detail

#endif

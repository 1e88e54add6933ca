// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the forces of every tet's own terms for the step kernel, batched over several tets at once
// (SIMD lanes), with the kernel chosen once at start-up from what the processor supports.
//
// Each batched kernel computes what add_tet_forces (tet_terms.hpp) computes, tet by tet, in lanes: the
// corners of W consecutive tets gathered into structure-of-arrays vectors, the volume gradient, the
// volume term and the 7 feature springs computed lane by lane, then each tet's 4 x 3 corner forces added
// to f in scalar code, one tet after the other (tets of a batch may share vertices). A feature of zero
// stiffness or with parallel edges (|a x b| = 0) contributes zero, as add_tet_forces skips it. The
// results equal add_tet_forces' up to rounding (the AVX2 kernel contracts to FMA). The 6 fibres of
// isotropic_fibres are batched the same way, in place of the feature springs.

#include "tet_terms_view.hpp"

namespace viscera::detail {

enum class TetKernel {
  scalar = 0,  // add_tet_forces, one tet after the other
  sse2 = 1,    // 2 lanes (SSE2 on x86-64, the compiler's generic vectors elsewhere)
  avx2 = 2,    // 4 lanes, AVX2 + FMA: only where the processor has both
};

// the name of a kernel ("scalar", "sse2", "avx2")
const char* tet_kernel_name(TetKernel kernel);
// whether the kernel is compiled in and this processor runs it (scalar and sse2 always)
bool tet_kernel_available(TetKernel kernel);
// the kernel add_all_tet_forces uses: the widest available one, chosen once at start-up
TetKernel tet_kernel();

// adds the forces of all tets' own terms to f (#V x 3), as add_tet_forces(m, t, x, v, elastic, f) for
// t = 0 .. nt - 1 does: the elastic part when `elastic`, the damping part when v (#V x 3) is given.
// Allocates nothing, locks nothing.
void add_all_tet_forces(const TetTermsView& m, const double* x, const double* v, bool elastic, double* f);
// the same through a given kernel, which must be available (the tail of fewer tets than the lane width
// through add_tet_forces)
void add_all_tet_forces(TetKernel kernel, const TetTermsView& m, const double* x, const double* v, bool elastic,
                        double* f);

// the batched kernels on tets [begin, begin + W * batches): W = 2 (sse2), 4 (avx2)
void add_tet_forces_sse2(const TetTermsView& m, int begin, int batches, const double* x, const double* v, bool elastic,
                         double* f);
void add_tet_forces_avx2(const TetTermsView& m, int begin, int batches, const double* x, const double* v, bool elastic,
                         double* f);

}  // namespace viscera::detail

/* ns_sim_run compiled for AVX (chosen by ns_sim_run when ns_stage.avx is set): the whole loop
 * in one function, the AVX kernels of the stage and the paired controllers inlined, and the
 * SSE2/scalar code in 3-operand VEX form. Same operations in the same order as ns_sim.c
 * (no FMA: AVX alone does not contract), so the same bits (csrc/tests/test_simd.c). */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-tree-vectorize")
#endif
#if defined(__GNUC__) && defined(__x86_64__) && defined(__SSE2__) && !defined(NS_NO_SIMD) && !defined(NS_NO_AVX)
#pragma GCC target("avx")
#define NS_AVX_TU 1
#include "ns_sim_impl.h"

__attribute__((visibility("hidden"))) ns_status ns_sim_run_avx(ns_stage *st, const ns_loop *loop, const double *r,
                                                              const double *uff, size_t n, double *pos,
                                                              double *meas_v, double *u_dac, ns_sim_stats *stats);
ns_status ns_sim_run_avx(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                         double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats) {
    return ns_sim_loop(st, loop, r, uff, n, pos, meas_v, u_dac, stats);
}
#else
typedef int ns_sim_avx_unused;   /* ISO C: a translation unit is not empty */
#endif

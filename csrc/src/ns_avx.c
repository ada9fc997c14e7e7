/* The AVX builds of the two entry points that have one (ns_simd.h): ns_sim_run and
 * ns_stage_step, chosen by their SSE2 builds (ns_sim.c, ns_stage.c) when the stage's CPU has
 * AVX. The whole loop is one function here, the AVX kernels of the stage and of the paired
 * controllers inlined, the SSE2/scalar code in 3-operand VEX form. Same operations in the
 * same order as the SSE2 build, so the same bits (csrc/tests/test_simd.c, test_sim_avx.c).
 * Nothing here calls back into ns_sim.c or ns_stage.c; the kernels come from ns_kernels.h. Where there is no AVX build
 * (NS_SIMD_AVX_BUILD 0) this file compiles a second copy that is never chosen. */
#define NS_SIMD_AVX_TU 1
#include "ns_simd.h"       /* first: compiler settings, SIMD builds (AVX here) */
#include "ns_kernels.h"

ns_status ns_sim_run_avx(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                         double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats) {
    return ns_sim_loop(st, loop, r, uff, n, pos, meas_v, u_dac, stats);
}

void ns_stage_step_avx(ns_stage *st, const double *u, double *q, int *sat) { ns_stage_step_fast(st, u, q, sat); }

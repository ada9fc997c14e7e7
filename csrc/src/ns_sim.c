#include "ns_simd.h"       /* first: compiler settings, SIMD builds */
#include "ns_kernels.h"

/* The SSE2 (or scalar) build of the loop; the whole call goes to the AVX build (ns_avx.c)
 * when the stage chose it at init (ns_simd.h). */
ns_status ns_sim_run(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                     double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats) {
    if (ns_simd_use_avx(st)) return ns_sim_run_avx(st, loop, r, uff, n, pos, meas_v, u_dac, stats);
    return ns_sim_loop(st, loop, r, uff, n, pos, meas_v, u_dac, stats);
}

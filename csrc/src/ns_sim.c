/* GCC's -O3 vectorizers pack the short fixed-shape recursions of the step paths into
 * shuffles and spills that cost more than they save (yong2009 stage, measured: 56 -> 37 ns
 * per sample without them); the step paths are therefore compiled without them. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-tree-vectorize")
#endif
#include "ns_sim_impl.h"

#if NS_HAVE_AVX_KERNEL
__attribute__((visibility("hidden"))) ns_status ns_sim_run_avx(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                         double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats);
#endif

ns_status ns_sim_run(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                     double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats) {
#if NS_HAVE_AVX_KERNEL
    if (st && st->avx) return ns_sim_run_avx(st, loop, r, uff, n, pos, meas_v, u_dac, stats);
#endif
    return ns_sim_loop(st, loop, r, uff, n, pos, meas_v, u_dac, stats);
}

/* Internal: the loop of ns_sim_run (equations in ns_sim.h), compiled twice: in ns_sim.c
 * (SSE2, or scalar) and in ns_avx.c (AVX); the build of each picks the kernels (ns_simd.h),
 * with the same operations in the same order, so the same bits. */
#ifndef NANOSCAN_NS_SIM_IMPL_H
#define NANOSCAN_NS_SIM_IMPL_H

#include "ns_simd.h"       /* first: compiler settings, SIMD builds */
#include <math.h>
#include "nanoscan/ns_sim.h"
#include "ns_modal_impl.h"
#include "ns_ss_impl.h"
#include "ns_stage_impl.h"

static inline ns_status ns_sim_loop(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                     double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats) {
    ns_ss *kx = NULL, *ky = NULL, *kxy = NULL;
    ns_modal *mx = NULL, *my = NULL;
    int delay = 0, a;
    size_t k;
    double pending[2] = {0.0, 0.0};
    double mpack[NS_MODAL_PAIR_MAX], mx2[NS_MODAL_PAIR_MAX];   /* paired modal controllers */
    int paired = 0;
    unsigned csr;
    ns_status s = NS_OK;
    if (!st || !st->cfg || !pos || !meas_v || !u_dac || !stats) return NS_ERR_ARG;
    stats->fail_index = n;
    stats->saturated[0] = stats->saturated[1] = 0;
    stats->adc_clipped[0] = stats->adc_clipped[1] = 0;
    if (loop) {
        kx = loop->kx; ky = loop->ky; kxy = loop->kxy; mx = loop->mx; my = loop->my;
        delay = loop->delay != 0;
        if ((kx == NULL) != (ky == NULL) || (mx == NULL) != (my == NULL)) return NS_ERR_ARG;
        if ((kxy != NULL) + (kx != NULL) + (mx != NULL) > 1) return NS_ERR_ARG;
        if (kx && (kx->nu != 1 || kx->ny != 1 || ky->nu != 1 || ky->ny != 1)) return NS_ERR_ARG;
        if (kxy && (kxy->nu != 2 || kxy->ny != 2)) return NS_ERR_ARG;
    }
    if (mx && ns_modal_pair_ok(mx, my)) {
        paired = 1;
        ns_modal_pair_pack(mx, my, mpack, mx2);
    }
    csr = ns_simd_ftz_begin();         /* subnormals flushed over the run (ns_simd.h) */
    for (k = 0; k < n; ++k) {
        double v[2], c[2], e[2];
        int sat[2];
        s = ns_stage_sample_fast(st, v, pos + 2 * k);
        if (s != NS_OK) { stats->fail_index = k; break; }
        meas_v[2 * k] = v[0];
        meas_v[2 * k + 1] = v[1];
        a = st->priv.adc_clip;
        stats->adc_clipped[0] += a & 1;
        stats->adc_clipped[1] += (a >> 1) & 1;
        c[0] = uff ? uff[2 * k] : 0.0;
        c[1] = uff ? uff[2 * k + 1] : 0.0;
        e[0] = (r ? r[2 * k] : 0.0) - v[0];
        e[1] = (r ? r[2 * k + 1] : 0.0) - v[1];
        if (paired) {
            double y[2];
            NS_SIMD_PICK(ns_modal_pair_step)(mpack, mx->n1, mx->n2, mx->d, my->d, mx2, e, y);
            c[0] += y[0]; c[1] += y[1];
        } else if (mx) {
            c[0] += ns_modal_step_fast(mx, e[0]);
            c[1] += ns_modal_step_fast(my, e[1]);
        } else if (kx) {
            double y;
            ns_ss_step_fast(kx, e, &y); c[0] += y;
            ns_ss_step_fast(ky, e + 1, &y); c[1] += y;
        } else if (kxy) {
            double y[2];
            ns_ss_step_fast(kxy, e, y);
            c[0] += y[0]; c[1] += y[1];
        }
        if (!isfinite(c[0]) || !isfinite(c[1])) { stats->fail_index = k; s = NS_ERR_NONFINITE; break; }
        if (delay) {
            ns_stage_step_fast(st, pending, u_dac + 2 * k, sat);
            pending[0] = c[0]; pending[1] = c[1];
        } else {
            ns_stage_step_fast(st, c, u_dac + 2 * k, sat);
        }
        stats->saturated[0] += sat[0];
        stats->saturated[1] += sat[1];
    }
    if (paired) ns_modal_pair_unpack(mx, my, mx2);
    ns_simd_ftz_end(csr);
    return s;
}

#endif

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

/* The loop's controller as the samples use it: one of the per-axis SISO pairs (ns_ss kx, ky;
 * ns_modal mx, my, stepped as a pair in pack/x2 when their shapes match) or one 2x2 kxy. */
typedef struct {
    ns_ss *kx, *ky, *kxy;
    ns_modal *mx, *my;
    int delay, paired;
    double *pack, *x2;           /* NS_MODAL_PAIR_MAX doubles each (caller's stack) */
} ns_sim_ctl;

/* Check loop (may be NULL: open loop) and bind it into q: NS_OK or NS_ERR_ARG. */
static inline ns_status ns_sim_bind(const ns_loop *loop, ns_sim_ctl *q, double *pack, double *x2) {
    q->kx = q->ky = q->kxy = NULL;
    q->mx = q->my = NULL;
    q->delay = q->paired = 0;
    q->pack = pack;
    q->x2 = x2;
    if (!loop) return NS_OK;
    q->kx = loop->kx; q->ky = loop->ky; q->kxy = loop->kxy; q->mx = loop->mx; q->my = loop->my;
    q->delay = loop->delay != 0;
    if ((q->kx == NULL) != (q->ky == NULL) || (q->mx == NULL) != (q->my == NULL)) return NS_ERR_ARG;
    if ((q->kxy != NULL) + (q->kx != NULL) + (q->mx != NULL) > 1) return NS_ERR_ARG;
    if (q->kx && (q->kx->nu != 1 || q->kx->ny != 1 || q->ky->nu != 1 || q->ky->ny != 1)) return NS_ERR_ARG;
    if (q->kxy && (q->kxy->nu != 2 || q->kxy->ny != 2)) return NS_ERR_ARG;
    if (q->mx && ns_modal_pair_ok(q->mx, q->my)) {
        q->paired = 1;
        ns_modal_pair_pack(q->mx, q->my, q->pack, q->x2);
    }
    return NS_OK;
}

/* c += K e (both axes). */
NS_SIMD_INLINE void ns_sim_control(const ns_sim_ctl *q, const double *e, double *c) {
    if (q->paired) {
        double y[2];
        NS_SIMD_PICK(ns_modal_pair_step)(q->pack, q->mx->n1, q->mx->n2, q->mx->d, q->my->d, q->x2, e, y);
        c[0] += y[0]; c[1] += y[1];
    } else if (q->mx) {
        c[0] += ns_modal_step_fast(q->mx, e[0]);
        c[1] += ns_modal_step_fast(q->my, e[1]);
    } else if (q->kx) {
        double y;
        ns_ss_step_fast(q->kx, e, &y); c[0] += y;
        ns_ss_step_fast(q->ky, e + 1, &y); c[1] += y;
    } else if (q->kxy) {
        double y[2];
        ns_ss_step_fast(q->kxy, e, y);
        c[0] += y[0]; c[1] += y[1];
    }
}

/* Supervision of a run (ns_sim.h): per axis, the samples of the current block of `hold`
 * samples that were saturated, and that had the error outside its envelope. */
typedef struct {
    long hold, n, sat[2], err[2];
    double err_v[2];
} ns_sim_watch;

static inline void ns_sim_watch_init(ns_sim_watch *w, const ns_loop *loop) {
    w->hold = (loop && loop->diverge_hold > 0) ? loop->diverge_hold : 0;
    w->n = w->sat[0] = w->sat[1] = w->err[0] = w->err[1] = 0;
    w->err_v[0] = loop ? loop->diverge_err_v[0] : 0.0;
    w->err_v[1] = loop ? loop->diverge_err_v[1] : 0.0;
}

/* Count one sample; at the end of a block, 1 (and the axis and cause in stats) when an axis
 * spent at least half of it saturated or outside its envelope, else 0 and a new block. */
static inline int ns_sim_watch_step(ns_sim_watch *w, const int *sat, const double *e, ns_sim_stats *stats) {
    int a;
    for (a = 0; a < 2; ++a) {
        w->sat[a] += sat[a] != 0;
        w->err[a] += w->err_v[a] > 0.0 && fabs(e[a]) > w->err_v[a];
    }
    if (++w->n < w->hold) return 0;
    for (a = 0; a < 2; ++a) {
        if (2 * w->sat[a] >= w->hold || 2 * w->err[a] >= w->hold) {
            stats->diverged_axis = a;
            stats->diverged_cause = 2 * w->sat[a] >= w->hold ? NS_DIVERGED_SATURATED : NS_DIVERGED_ENVELOPE;
            return 1;
        }
    }
    w->n = w->sat[0] = w->sat[1] = w->err[0] = w->err[1] = 0;
    return 0;
}

static inline ns_status ns_sim_loop(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                                    double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats) {
    double pending[2] = {0.0, 0.0};
    double pack[NS_MODAL_PAIR_MAX], x2[NS_MODAL_PAIR_MAX];   /* paired modal controllers */
    ns_sim_ctl q;
    ns_sim_watch w;
    size_t k;
    unsigned csr;
    ns_status s = NS_OK;
    if (!st || !st->cfg || !pos || !meas_v || !u_dac || !stats) return NS_ERR_ARG;
    stats->fail_index = n;
    stats->saturated[0] = stats->saturated[1] = 0;
    stats->adc_clipped[0] = stats->adc_clipped[1] = 0;
    stats->diverged_axis = -1;
    stats->diverged_cause = NS_DIVERGED_NONE;
    if (ns_sim_bind(loop, &q, pack, x2) != NS_OK) return NS_ERR_ARG;
    ns_sim_watch_init(&w, loop);
    csr = ns_simd_ftz_begin();         /* subnormals flushed over the run (ns_simd.h) */
    for (k = 0; k < n; ++k) {
        double v[2], c[2], e[2];
        int sat[2], a;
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
        ns_sim_control(&q, e, c);
        if (!isfinite(c[0]) || !isfinite(c[1])) { stats->fail_index = k; s = NS_ERR_NONFINITE; break; }
        if (q.delay) {
            ns_stage_step_fast(st, pending, u_dac + 2 * k, sat);
            pending[0] = c[0]; pending[1] = c[1];
        } else {
            ns_stage_step_fast(st, c, u_dac + 2 * k, sat);
        }
        stats->saturated[0] += sat[0];
        stats->saturated[1] += sat[1];
        if (w.hold && ns_sim_watch_step(&w, sat, e, stats)) { stats->fail_index = k; s = NS_DIVERGED; break; }
    }
    if (q.paired) ns_modal_pair_unpack(q.mx, q.my, q.x2);
    ns_simd_ftz_end(csr);
    return s;
}

#endif

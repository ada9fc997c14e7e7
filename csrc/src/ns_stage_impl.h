/* Internal: the hot paths of ns_stage (no argument checks), shared by ns_stage.c and
 * ns_sim.c so that ns_sim_run inlines them. The equations are those of ns_stage.h. */
#ifndef NANOSCAN_NS_STAGE_IMPL_H
#define NANOSCAN_NS_STAGE_IMPL_H

#include <math.h>
#include "nanoscan/ns_stage.h"
#include "ns_rng_impl.h"

/* SSE2 (baseline on x86-64) pairs two lanes of the recursions; every SIMD path adds in the
 * same order as the scalar path below it, so both give bit-identical results (tested by
 * csrc/tests/test_simd.c, which builds the scalar path with NS_NO_SIMD). */
#if defined(__SSE2__) && !defined(NS_NO_SIMD)
#include <emmintrin.h>
#define NS_USE_SSE2 1
#else
#define NS_USE_SSE2 0
#endif

/* Round to the nearest multiple of lsb (ties to even), exact for |v/lsb| < 2^51: adding and
 * subtracting 1.5 * 2^52 rounds in the default IEEE mode without a libm call (needs IEEE
 * semantics: do not build the core with -ffast-math). Beyond 2^51 steps v is returned. */
static inline double ns_round_lsb(double v, double lsb, double inv_lsb) {
    const double big = 6755399441055744.0;
    const double q = v * inv_lsb;
    if (!(fabs(q) < 2251799813685248.0)) return v;
    return ((q + big) - big) * lsb;
}

static inline void ns_stage_drift_knot(ns_stage *st) {
    const ns_stage_cfg *c = st->cfg;
    int a;
    for (a = 0; a < 2; ++a) {
        const ns_axis_cfg *ax = &c->axis[a];
        st->ou_next[a] = ax->drift_phi * st->ou[a] + ax->drift_innov_m * ns_rng_normal(&st->rng_drift);
        st->ou_slope[a] = (st->ou_next[a] - st->ou[a]) / (double)c->drift_decim;
    }
}

static inline void ns_stage_ring_push(ns_stage *st, double s0, double s1) {
    const int h = (st->head + 1 == st->ring_len) ? 0 : st->head + 1;
    st->head = h;
    st->ring[h] = s0;
    st->ring[st->ring_len + h] = s1;
}

static inline double ns_stage_ring_at(const ns_stage *st, int a, int back) {
    int i = st->head - back;
    if (i < 0) i += st->ring_len;
    return st->ring[a * st->ring_len + i];
}

/* ns_stage_sample without checks: v[2] ADC volts, p[2] positions. */
static inline ns_status ns_stage_sample_fast(ns_stage *st, double *v, double *p) {
    const ns_stage_cfg *c = st->cfg;
    const unsigned fl = st->flags;
    const double s0 = st->out[0], s1 = st->out[1];
    int a, clip = 0;
    if (!isfinite(s0) || !isfinite(s1)) return NS_ERR_NONFINITE;
    ns_stage_ring_push(st, s0, s1);
    for (a = 0; a < 2; ++a) {
        const ns_axis_cfg *ax = &c->axis[a];
        double drift = 0.0, va;
        if (fl & NS_FX_DRIFT)
            drift = ax->drift_rate_m_per_s * ((double)st->k * c->dt_s) + st->ou[a] + st->ou_slope[a] * (double)st->ou_j;
        va = ns_stage_ring_at(st, a, c->delay_sub[a]) + drift * st->inv_sensor_gain[a];
        if (fl & NS_FX_NOISE) va += ax->noise_sigma_v * ns_rng_normal_fast(&st->rng_noise);
        if (fl & NS_FX_QUANTIZATION) {
            const double hi = ax->adc_range_v - ax->adc_lsb_v;
            va = ns_round_lsb(va, ax->adc_lsb_v, st->inv_adc_lsb[a]);
            if (va > hi) { va = hi; clip |= 1 << a; }
            if (va < -ax->adc_range_v) { va = -ax->adc_range_v; clip |= 1 << a; }
        } else if (fl & NS_FX_SATURATION) {
            if (va > ax->adc_range_v) { va = ax->adc_range_v; clip |= 1 << a; }
            if (va < -ax->adc_range_v) { va = -ax->adc_range_v; clip |= 1 << a; }
        }
        v[a] = va;
        p[a] = st->out[2 + a] + drift;
    }
    st->adc_clip = clip;
    if ((fl & NS_FX_DRIFT) && ++st->ou_j == c->drift_decim) {
        st->ou[0] = st->ou_next[0];
        st->ou[1] = st->ou_next[1];
        st->ou_j = 0;
        ns_stage_drift_knot(st);
    }
    st->sampled = 1;
    return NS_OK;
}

/* sum_{j >= from} w_j y_j, in increasing j. */
static inline double ns_stage_play_tail(const double *w, const double *y, int from, int n) {
    double t = 0.0;
    int j;
    for (j = from; j < n; ++j) t += w[j] * y[j];
    return t;
}

/* The play operators of axis a, lazily (sorted thresholds; ns_stage.h): returns h. */
static inline double ns_stage_play_lazy(ns_stage *st, int a, double d) {
    const ns_axis_cfg *ax = &st->cfg->axis[a];
    const double *restrict r = ax->play_r;
    double *restrict y = st->play[a];
    const double hd = st->hyst_d[a];
    const int n = ax->n_play;
    int P = st->hyst_p[a], s = st->hyst_s[a], changed = 0;
    double h;
    if (d == hd) return st->hyst_h[a];            /* nothing moves */
    if ((d > hd ? 1 : -1) != s) {                 /* reversal: the dragged operators stop */
        int j;
        if (s > 0)
            for (j = 0; j < P; ++j) y[j] = hd - r[j];
        else
            for (j = 0; j < P; ++j) y[j] = hd + r[j];
        s = d > hd ? 1 : -1;
        P = 0;
        changed = 1;
    }
    if (s > 0) {
        while (P < n && d - r[P] > y[P]) { ++P; changed = 1; }
    } else {
        while (P < n && d + r[P] < y[P]) { ++P; changed = 1; }
    }
    if (changed) st->hyst_tail[a] = ns_stage_play_tail(ax->play_w, y, P, n);
    h = st->play_wsum[a][P] * d;
    h = (s > 0 ? h - st->play_wrsum[a][P] : h + st->play_wrsum[a][P]) + st->hyst_tail[a];
    st->hyst_p[a] = P;
    st->hyst_s[a] = s;
    st->hyst_d[a] = d;
    st->hyst_h[a] = h;
    return h;
}

/* Actuator of axis a (DAC, amplifier, hysteresis, creep): returns the drive w [u volts]. */
static inline double ns_stage_actuator(ns_stage *st, int a, double u, double *q_out, int *sat) {
    const ns_axis_cfg *ax = &st->cfg->axis[a];
    const unsigned fl = st->flags;
    const double bias = ax->amp_bias_v;
    double q = u, V, d, e;
    int clipped = 0;
    if (fl & NS_FX_QUANTIZATION) {
        const double hi = ax->dac_range_v - ax->dac_lsb_v;
        q = ns_round_lsb(q, ax->dac_lsb_v, st->inv_dac_lsb[a]);
        if (q > hi) { q = hi; clipped = 1; }
        if (q < -ax->dac_range_v) { q = -ax->dac_range_v; clipped = 1; }
    } else if (fl & NS_FX_SATURATION) {
        if (q > ax->dac_range_v) { q = ax->dac_range_v; clipped = 1; }
        if (q < -ax->dac_range_v) { q = -ax->dac_range_v; clipped = 1; }
    }
    if (!(fl & NS_FX_SATURATION)) clipped = 0;   /* quantization alone: codes, no count */
    V = bias + ax->amp_gain * q;
    if (fl & NS_FX_SATURATION) {
        if (V > ax->v_max) { V = ax->v_max; clipped = 1; }
        if (V < ax->v_min) { V = ax->v_min; clipped = 1; }
    }
    d = V - bias;
    if ((fl & NS_FX_HYSTERESIS) && ax->n_play > 0 && st->hyst_lazy[a]) {
        d = ns_stage_play_lazy(st, a, d);
    } else if ((fl & NS_FX_HYSTERESIS) && ax->n_play > 0) {
        double *restrict y = st->play[a];
        const double *restrict r = ax->play_r;
        const double *restrict w = ax->play_w;
        const int n = ax->n_play;
        double h0 = 0.0, h1 = 0.0;
        int i = 0;
#if NS_USE_SSE2
        {
            const __m128d dv = _mm_set1_pd(d);
            __m128d hv = _mm_setzero_pd();
            for (; i + 1 < n; i += 2) {
                const __m128d rv = _mm_loadu_pd(r + i);
                __m128d yv = _mm_loadu_pd(y + i);
                yv = _mm_min_pd(_mm_max_pd(yv, _mm_sub_pd(dv, rv)), _mm_add_pd(dv, rv));
                _mm_storeu_pd(y + i, yv);
                hv = _mm_add_pd(hv, _mm_mul_pd(_mm_loadu_pd(w + i), yv));
            }
            h0 = _mm_cvtsd_f64(hv);
            h1 = _mm_cvtsd_f64(_mm_unpackhi_pd(hv, hv));
        }
#else
        for (; i + 1 < n; i += 2) {
            double y0 = y[i], y1 = y[i + 1];
            const double lo0 = d - r[i], hi0 = d + r[i], lo1 = d - r[i + 1], hi1 = d + r[i + 1];
            y0 = y0 > lo0 ? y0 : lo0;
            y0 = y0 < hi0 ? y0 : hi0;
            y1 = y1 > lo1 ? y1 : lo1;
            y1 = y1 < hi1 ? y1 : hi1;
            y[i] = y0;
            y[i + 1] = y1;
            h0 += w[i] * y0;
            h1 += w[i + 1] * y1;
        }
#endif
        if (i < n) {
            double y0 = y[i];
            const double lo0 = d - r[i], hi0 = d + r[i];
            y0 = y0 > lo0 ? y0 : lo0;
            y0 = y0 < hi0 ? y0 : hi0;
            y[i] = y0;
            h0 += w[i] * y0;
        }
        d = h0 + h1;
    }
    e = d * st->inv_gain[a];
    if ((fl & NS_FX_CREEP) && ax->n_creep > 0) {
        double *restrict z = st->creep[a];
        const double *restrict al = ax->creep_alpha;
        const double *restrict wa = ax->creep_a;
        const int n = ax->n_creep;
        double c0 = 0.0, c1 = 0.0;
        int i = 0;
#if NS_USE_SSE2
        {
            const __m128d ev = _mm_set1_pd(e);
            __m128d cv = _mm_setzero_pd();
            for (; i + 1 < n; i += 2) {
                __m128d zv = _mm_loadu_pd(z + i);
                zv = _mm_add_pd(zv, _mm_mul_pd(_mm_loadu_pd(al + i), _mm_sub_pd(ev, zv)));
                _mm_storeu_pd(z + i, zv);
                cv = _mm_add_pd(cv, _mm_mul_pd(_mm_loadu_pd(wa + i), zv));
            }
            c0 = _mm_cvtsd_f64(cv);
            c1 = _mm_cvtsd_f64(_mm_unpackhi_pd(cv, cv));
        }
#else
        for (; i + 1 < n; i += 2) {
            const double z0 = z[i] + al[i] * (e - z[i]);
            const double z1 = z[i + 1] + al[i + 1] * (e - z[i + 1]);
            z[i] = z0;
            z[i + 1] = z1;
            c0 += wa[i] * z0;
            c1 += wa[i + 1] * z1;
        }
#endif
        if (i < n) {
            const double z0 = z[i] + al[i] * (e - z[i]);
            z[i] = z0;
            c0 += wa[i] * z0;
        }
        e += c0 + c1;
    }
    q_out[a] = q;
    sat[a] = clipped;
    return e;
}

/* One substep x <- Phi x + Gamma w fused with out = [c_v; c_p] x + [d_v; d_p] w at its end.
 * 1x1 and 2x2 blocks stream through the repacked coefficients (pack_blocks in ns_stage.c);
 * larger blocks (fallbacks) use the cfg arrays. Sums: out = ((1x1 part) + (2x2 part) +
 * (larger blocks)) + feed-through, each part accumulated block by block. */
static inline void ns_stage_substep(ns_stage *st) {
    const ns_stage_cfg *c = st->cfg;
    const int n = c->n_states, nb = c->n_blocks, n1 = st->n1, n2 = st->n2;
    const double *restrict pk = st->pack;
    const double w0 = st->w[0], w1 = st->w[1];
    double *restrict x = st->x;
    double a0 = 0, a1 = 0, a2 = 0, a3 = 0;      /* 1x1 part: v_x, v_y, p_x, p_y */
    double b0, b1, b2, b3;                      /* 2x2 part */
    int b, off;
    for (b = 0; b < n1; ++b, pk += 7) {
        const double y0 = pk[0] * x[b] + (pk[1] * w0 + pk[2] * w1);
        x[b] = y0;
        a0 += pk[3] * y0;
        a1 += pk[4] * y0;
        a2 += pk[5] * y0;
        a3 += pk[6] * y0;
    }
    off = n1;
#if NS_USE_SSE2
    {
        const __m128d w0b = _mm_set1_pd(w0), w1b = _mm_set1_pd(w1);
        __m128d av = _mm_setzero_pd(), ap = _mm_setzero_pd();   /* (v_x, v_y), (p_x, p_y) */
        for (b = 0; b < n2; ++b, pk += 16, off += 2) {
            const __m128d xv = _mm_loadu_pd(x + off);
            const __m128d x0 = _mm_unpacklo_pd(xv, xv), x1 = _mm_unpackhi_pd(xv, xv);
            const __m128d gw = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk + 4), w0b), _mm_mul_pd(_mm_loadu_pd(pk + 6), w1b));
            const __m128d y = _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk), x0), _mm_mul_pd(_mm_loadu_pd(pk + 2), x1)), gw);
            const __m128d y0 = _mm_unpacklo_pd(y, y), y1 = _mm_unpackhi_pd(y, y);
            _mm_storeu_pd(x + off, y);
            av = _mm_add_pd(av, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk + 8), y0), _mm_mul_pd(_mm_loadu_pd(pk + 10), y1)));
            ap = _mm_add_pd(ap, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk + 12), y0), _mm_mul_pd(_mm_loadu_pd(pk + 14), y1)));
        }
        b0 = _mm_cvtsd_f64(av); b1 = _mm_cvtsd_f64(_mm_unpackhi_pd(av, av));
        b2 = _mm_cvtsd_f64(ap); b3 = _mm_cvtsd_f64(_mm_unpackhi_pd(ap, ap));
    }
#else
    b0 = b1 = b2 = b3 = 0.0;
    for (b = 0; b < n2; ++b, pk += 16, off += 2) {
        const double x0 = x[off], x1 = x[off + 1];
        const double y0 = (pk[0] * x0 + pk[2] * x1) + (pk[4] * w0 + pk[6] * w1);
        const double y1 = (pk[1] * x0 + pk[3] * x1) + (pk[5] * w0 + pk[7] * w1);
        x[off] = y0;
        x[off + 1] = y1;
        b0 += pk[8] * y0 + pk[10] * y1;
        b1 += pk[9] * y0 + pk[11] * y1;
        b2 += pk[12] * y0 + pk[14] * y1;
        b3 += pk[13] * y0 + pk[15] * y1;
    }
#endif
    a0 += b0; a1 += b1; a2 += b2; a3 += b3;
    if (n1 + n2 < nb) {
        const double *restrict phi = c->phi + n1 + 4 * n2;
        const double *restrict g = c->gamma + 2 * off;
        double *restrict xn = st->xn;
        double e0 = 0, e1 = 0, e2 = 0, e3 = 0;
        for (b = n1 + n2; b < nb; ++b) {
            const int m = c->block_size[b];
            int i, j;
            for (i = 0; i < m; ++i) {
                double acc = g[2 * i] * w0 + g[2 * i + 1] * w1;
                for (j = 0; j < m; ++j) acc += phi[i * m + j] * x[off + j];
                xn[i] = acc;
            }
            for (i = 0; i < m; ++i) {
                const double y0 = xn[i];
                x[off + i] = y0;
                e0 += c->c_v[off + i] * y0;
                e1 += c->c_v[n + off + i] * y0;
                e2 += c->c_p[off + i] * y0;
                e3 += c->c_p[n + off + i] * y0;
            }
            phi += (size_t)m * m;
            g += 2 * m;
            off += m;
        }
        a0 += e0; a1 += e1; a2 += e2; a3 += e3;
    }
    st->out[0] = a0 + (c->d_v[0] * w0 + c->d_v[1] * w1);
    st->out[1] = a1 + (c->d_v[2] * w0 + c->d_v[3] * w1);
    st->out[2] = a2 + (c->d_p[0] * w0 + c->d_p[1] * w1);
    st->out[3] = a3 + (c->d_p[2] * w0 + c->d_p[3] * w1);
}

/* ns_stage_step without checks (u finite): q[2] DAC values, sat[2] clip flags. */
static inline void ns_stage_step_fast(ns_stage *st, const double *u, double *q, int *sat) {
    const int M = st->cfg->oversample;
    int j;
    st->w[0] = ns_stage_actuator(st, 0, u[0], q, sat);
    st->w[1] = ns_stage_actuator(st, 1, u[1], q, sat);
    ns_stage_substep(st);
    for (j = 1; j < M; ++j) {              /* intermediate substeps go into the delay line */
        ns_stage_ring_push(st, st->out[0], st->out[1]);
        ns_stage_substep(st);
    }
    st->k++;
    st->sampled = 0;
}

#endif

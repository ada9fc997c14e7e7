/* Internal: the static inline kernels of the stage (ns_stage.h) and of the closed loop of
 * ns_sim_run (ns_sim.h), in one place. ns_stage.c and ns_sim.c compile them in their SSE2 (or
 * scalar) build, ns_avx.c in its AVX build (ns_simd.h picks the kernels), with the same
 * operations in the same order, so the same bits. None of the three refers to another's code
 * except through this header and the two AVX entry points of ns_avx.c. */
#ifndef NANOSCAN_NS_KERNELS_H
#define NANOSCAN_NS_KERNELS_H

/* ---- the stage ---- */
/* Internal: the hot paths of ns_stage (no argument checks), shared by ns_stage.c, ns_sim.c
 * and ns_avx.c so that ns_sim_run inlines them. The equations are those of ns_stage.h.
 * Kernels come as ..._scalar, ..._sse2 and ..._avx versions with the same bits; the
 * build of each translation unit picks one (ns_simd.h). */

#include "ns_simd.h"       /* first: compiler settings, SIMD builds */
#include <math.h>
#include "nanoscan/ns_stage.h"
#include "ns_rng_impl.h"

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
        st->priv.ou_next[a] = ax->drift_phi * st->priv.ou[a] + ax->drift_innov_m * ns_rng_normal(&st->priv.rng_drift);
        st->priv.ou_slope[a] = (st->priv.ou_next[a] - st->priv.ou[a]) / (double)c->drift_decim;
    }
}

static inline void ns_stage_ring_push(ns_stage *st, double s0, double s1) {
    const int h = (st->priv.head + 1 == st->priv.ring_len) ? 0 : st->priv.head + 1;
    st->priv.head = h;
    st->priv.ring[h] = s0;
    st->priv.ring[st->priv.ring_len + h] = s1;
}

static inline double ns_stage_ring_at(const ns_stage *st, int a, int back) {
    int i = st->priv.head - back;
    if (i < 0) i += st->priv.ring_len;
    return st->priv.ring[a * st->priv.ring_len + i];
}

/* The ADC of both axes (QUANTIZATION / SATURATION in fl): v = the readings of va [V];
 * returns the clip flags (bit a: axis a clipped). */
static inline int ns_stage_adc_scalar(const ns_stage_private *pr, unsigned fl, const double *va, double *v) {
    int clip = 0, a;
    for (a = 0; a < 2; ++a) {
        double x = va[a];
        if (fl & (NS_FX_QUANTIZATION | NS_FX_SATURATION)) {
            double hi = pr->adc_hi[a];
            if (fl & NS_FX_QUANTIZATION) {
                x = ns_round_lsb(x, pr->adc_lsb[a], pr->inv_adc_lsb[a]);
                hi = pr->adc_qhi[a];
            }
            if (x > hi) { x = hi; clip |= 1 << a; }
            if (x < pr->adc_lo[a]) { x = pr->adc_lo[a]; clip |= 1 << a; }
        }
        v[a] = x;
    }
    return clip;
}

#if NS_SIMD_SSE2
/* x in lane 0, y in lane 1; the operations of ns_stage_adc_scalar. */
static inline int ns_stage_adc_sse2(const ns_stage_private *pr, unsigned fl, const double *va, double *v) {
    __m128d q, m, hi;
    const __m128d lo = _mm_loadu_pd(pr->adc_lo);
    if (!(fl & (NS_FX_QUANTIZATION | NS_FX_SATURATION))) {
        v[0] = va[0];
        v[1] = va[1];
        return 0;
    }
    q = _mm_set_pd(va[1], va[0]);
    if (fl & NS_FX_QUANTIZATION) {
        const __m128d big = _mm_set1_pd(6755399441055744.0);
        const __m128d sc = _mm_mul_pd(q, _mm_loadu_pd(pr->inv_adc_lsb));
        const __m128d ok = _mm_cmplt_pd(_mm_andnot_pd(_mm_set1_pd(-0.0), sc), _mm_set1_pd(2251799813685248.0));
        const __m128d rq = _mm_mul_pd(_mm_sub_pd(_mm_add_pd(sc, big), big), _mm_loadu_pd(pr->adc_lsb));
        q = _mm_or_pd(_mm_and_pd(ok, rq), _mm_andnot_pd(ok, q));
        hi = _mm_loadu_pd(pr->adc_qhi);
    } else {
        hi = _mm_loadu_pd(pr->adc_hi);
    }
    m = _mm_cmpgt_pd(q, hi);
    q = _mm_min_pd(q, hi);
    m = _mm_or_pd(m, _mm_cmplt_pd(q, lo));
    q = _mm_max_pd(q, lo);
    _mm_storeu_pd(v, q);
    return _mm_movemask_pd(m);
}
#endif

/* ns_stage_sample without checks: v[2] ADC volts, p[2] positions. */
static inline ns_status ns_stage_sample_fast(ns_stage *st, double *v, double *p) {
    const ns_stage_cfg *c = st->cfg;
    const unsigned fl = st->flags;
    const double s0 = st->priv.out[0], s1 = st->priv.out[1];
    int clip;
    double drift[2] = {0.0, 0.0}, va[2];
    if (!isfinite(s0) || !isfinite(s1)) return NS_ERR_NONFINITE;
    ns_stage_ring_push(st, s0, s1);
    if (fl & NS_FX_DRIFT) {
        const double t = (double)(int64_t)st->k * c->dt_s, j = (double)st->priv.ou_j;   /* k < 2^63: one conversion */
        drift[0] = st->priv.drift_rate[0] * t + st->priv.ou[0] + st->priv.ou_slope[0] * j;
        drift[1] = st->priv.drift_rate[1] * t + st->priv.ou[1] + st->priv.ou_slope[1] * j;
    }
    va[0] = ns_stage_ring_at(st, 0, c->delay_sub[0]) + drift[0] * st->priv.inv_sensor_gain[0];
    va[1] = ns_stage_ring_at(st, 1, c->delay_sub[1]) + drift[1] * st->priv.inv_sensor_gain[1];
    if (fl & NS_FX_NOISE) {
        const double n0 = ns_rng_normal_fast(&st->priv.rng_noise);
        const double n1 = ns_rng_normal_fast(&st->priv.rng_noise);
        va[0] += st->priv.noise_sigma[0] * n0;
        va[1] += st->priv.noise_sigma[1] * n1;
    }
    p[0] = st->priv.out[2] + drift[0];
    p[1] = st->priv.out[3] + drift[1];
    clip = NS_SIMD_PICK2(ns_stage_adc)(&st->priv, fl, va, v);
    st->priv.adc_clip = clip;
    /* a finite stage output can still give an infinite reading or position (a huge sensor
     * gain, drift or delayed value): the run ends here, as ns_sim.h promises */
    if (!isfinite(v[0]) || !isfinite(v[1]) || !isfinite(p[0]) || !isfinite(p[1])) return NS_ERR_NONFINITE;
    if ((fl & NS_FX_DRIFT) && ++st->priv.ou_j == c->drift_decim) {
        st->priv.ou[0] = st->priv.ou_next[0];
        st->priv.ou[1] = st->priv.ou_next[1];
        st->priv.ou_j = 0;
        ns_stage_drift_knot(st);
    }
    st->priv.sampled = 1;
    return NS_OK;
}

/* sum_{j >= from} w_j y_j, in increasing j. */
static inline double ns_stage_play_tail(const double *w, const double *y, int from, int n) {
    double t = 0.0;
    int j;
    for (j = from; j < n; ++j) t += w[j] * y[j];
    return t;
}

/* The play operators of axis a, lazily (sorted thresholds; ns_stage.h): returns h.
 * h = hyst_gw d + hyst_c with hyst_gw = W_P and hyst_c = (tail -+ S_P), refreshed when P, s
 * or the tail change. */
static inline double ns_stage_play_lazy(ns_stage *st, int a, double d) {
    const ns_axis_cfg *ax = &st->cfg->axis[a];
    const double *restrict r = ax->play_r;
    double *restrict y = st->priv.play[a];
    const double hd = st->priv.hyst_d[a];
    const int n = ax->n_play;
    int P = st->priv.hyst_p[a], s = st->priv.hyst_s[a], changed = 0;
    double h;
    if (d == hd) return st->priv.hyst_h[a];            /* nothing moves */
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
    if (changed) {
        const double tail = ns_stage_play_tail(ax->play_w, y, P, n);
        st->priv.hyst_tail[a] = tail;
        st->priv.hyst_gw[a] = st->priv.play_wsum[a][P];
        st->priv.hyst_c[a] = s > 0 ? tail - st->priv.play_wrsum[a][P] : tail + st->priv.play_wrsum[a][P];
        st->priv.hyst_p[a] = P;
        st->priv.hyst_s[a] = s;
    }
    h = st->priv.hyst_gw[a] * d + st->priv.hyst_c[a];
    st->priv.hyst_d[a] = d;
    st->priv.hyst_h[a] = h;
    return h;
}

/* The play recursion itself (unsorted thresholds): returns h. */
static inline double ns_stage_play_plain(ns_stage *st, int a, double d) {
    const ns_axis_cfg *ax = &st->cfg->axis[a];
    double *restrict y = st->priv.play[a];
    const double *restrict r = ax->play_r;
    const double *restrict w = ax->play_w;
    double h = 0.0;
    int i;
    for (i = 0; i < ax->n_play; ++i) {
        double y0 = y[i];
        const double lo0 = d - r[i], hi0 = d + r[i];
        y0 = y0 > lo0 ? y0 : lo0;
        y0 = y0 < hi0 ? y0 : hi0;
        y[i] = y0;
        h += w[i] * y0;
    }
    return h;
}

/* Creep terms in twos (n even; layout in ns_stage.c): zeta_i <- beta_i zeta_i + gamma_i e
 * and c = (sum over even i of beta_i zeta_i) + (sum over odd i), per axis, each sum in
 * increasing i (zeta before the update). */
static inline void ns_stage_creep_scalar(const double *restrict cb, int n, double *restrict z, const double *e,
                                         double *c) {
    double ce[2] = {0.0, 0.0}, co[2] = {0.0, 0.0};
    int i, a;
    for (i = 0; i < n; i += 2, cb += 8, z += 4)
        for (a = 0; a < 2; ++a) {
            const double b0 = cb[a] * z[a], b1 = cb[2 + a] * z[2 + a];
            z[a] = b0 + cb[4 + a] * e[a];
            z[2 + a] = b1 + cb[6 + a] * e[a];
            ce[a] += b0;
            co[a] += b1;
        }
    c[0] = ce[0] + co[0];
    c[1] = ce[1] + co[1];
}

#if NS_SIMD_SSE2
/* Both axes in the lanes of one register, even and odd terms in two. */
static inline void ns_stage_creep_sse2(const double *restrict cb, int n, double *restrict z, const double *e,
                                       double *c) {
    const __m128d ev = _mm_set_pd(e[1], e[0]);    /* written as scalars: no store-forwarding stall */
    __m128d ce = _mm_setzero_pd(), co = _mm_setzero_pd();
    int i;
    for (i = 0; i < n; i += 2, cb += 8, z += 4) {
        const __m128d b0 = _mm_mul_pd(_mm_loadu_pd(cb), _mm_loadu_pd(z));
        const __m128d b1 = _mm_mul_pd(_mm_loadu_pd(cb + 2), _mm_loadu_pd(z + 2));
        _mm_storeu_pd(z, _mm_add_pd(b0, _mm_mul_pd(_mm_loadu_pd(cb + 4), ev)));
        _mm_storeu_pd(z + 2, _mm_add_pd(b1, _mm_mul_pd(_mm_loadu_pd(cb + 6), ev)));
        ce = _mm_add_pd(ce, b0);
        co = _mm_add_pd(co, b1);
    }
    _mm_storeu_pd(c, _mm_add_pd(ce, co));
}
#endif

#if NS_SIMD_AVX
/* Both axes, even and odd terms, in the four lanes of one register. */
static inline void ns_stage_creep_avx(const double *restrict cb, int n, double *restrict z, const double *e,
                                      double *c) {
    const __m128d e2 = _mm_set_pd(e[1], e[0]);   /* e was written as two scalars: no 16-byte load */
    const __m256d ev = _mm256_insertf128_pd(_mm256_castpd128_pd256(e2), e2, 1);
    __m256d cq = _mm256_setzero_pd();
    int i;
    for (i = 0; i < n; i += 2, cb += 8, z += 4) {
        const __m256d bz = _mm256_mul_pd(_mm256_loadu_pd(cb), _mm256_loadu_pd(z));
        _mm256_storeu_pd(z, _mm256_add_pd(bz, _mm256_mul_pd(_mm256_loadu_pd(cb + 4), ev)));
        cq = _mm256_add_pd(cq, bz);
    }
    _mm_storeu_pd(c, _mm_add_pd(_mm256_castpd256_pd128(cq), _mm256_extractf128_pd(cq, 1)));
}
#endif

/* DAC and amplifier of both axes for DAC inputs u[2]: q[2] the DAC values, d[2] = V - bias
 * the actuator inputs; returns the clip flags (bit a: axis a clipped, SATURATION on). */
static inline int ns_stage_dac_scalar(const ns_stage_private *pr, unsigned fl, const double *u, double *q_out,
                                      double *d) {
    int clip = 0, a;
    for (a = 0; a < 2; ++a) {
        double q = u[a], V;
        int m = 0;
        if (fl & NS_FX_QUANTIZATION) {
            q = ns_round_lsb(q, pr->act_lsb[a], pr->inv_dac_lsb[a]);
            if (q > pr->act_qhi[a]) { m = 1; q = pr->act_qhi[a]; }
            if (q < pr->act_lo[a]) { m = 1; q = pr->act_lo[a]; }
        } else if (fl & NS_FX_SATURATION) {
            if (q > pr->act_hi[a]) { m = 1; q = pr->act_hi[a]; }
            if (q < pr->act_lo[a]) { m = 1; q = pr->act_lo[a]; }
        }
        V = pr->act_bias[a] + pr->act_gain[a] * q;
        if (fl & NS_FX_SATURATION) {
            if (V > pr->act_vmax[a]) { m = 1; V = pr->act_vmax[a]; }
            if (V < pr->act_vmin[a]) { m = 1; V = pr->act_vmin[a]; }
            clip |= m << a;
        }
        q_out[a] = q;
        d[a] = V - pr->act_bias[a];
    }
    return clip;
}

#if NS_SIMD_SSE2
/* x in lane 0, y in lane 1; the operations of ns_stage_dac_scalar. */
static inline int ns_stage_dac_sse2(const ns_stage_private *pr, unsigned fl, const double *u, double *q_out,
                                    double *d) {
    __m128d q = _mm_set_pd(u[1], u[0]), m = _mm_setzero_pd(), V;   /* u: two scalar stores */
    const __m128d bias = _mm_loadu_pd(pr->act_bias);
    int clip = 0;                                  /* quantization alone: codes, no count */
    if (fl & NS_FX_QUANTIZATION) {
        const __m128d big = _mm_set1_pd(6755399441055744.0), lsb = _mm_loadu_pd(pr->act_lsb);
        const __m128d sc = _mm_mul_pd(q, _mm_loadu_pd(pr->inv_dac_lsb));
        const __m128d ok = _mm_cmplt_pd(_mm_andnot_pd(_mm_set1_pd(-0.0), sc), _mm_set1_pd(2251799813685248.0));
        const __m128d rq = _mm_mul_pd(_mm_sub_pd(_mm_add_pd(sc, big), big), lsb);
        const __m128d hi = _mm_loadu_pd(pr->act_qhi), lo = _mm_loadu_pd(pr->act_lo);
        q = _mm_or_pd(_mm_and_pd(ok, rq), _mm_andnot_pd(ok, q));
        m = _mm_cmpgt_pd(q, hi);
        q = _mm_min_pd(q, hi);
        m = _mm_or_pd(m, _mm_cmplt_pd(q, lo));
        q = _mm_max_pd(q, lo);
    } else if (fl & NS_FX_SATURATION) {
        const __m128d hi = _mm_loadu_pd(pr->act_hi), lo = _mm_loadu_pd(pr->act_lo);
        m = _mm_cmpgt_pd(q, hi);
        q = _mm_min_pd(q, hi);
        m = _mm_or_pd(m, _mm_cmplt_pd(q, lo));
        q = _mm_max_pd(q, lo);
    }
    V = _mm_add_pd(bias, _mm_mul_pd(_mm_loadu_pd(pr->act_gain), q));
    if (fl & NS_FX_SATURATION) {
        const __m128d vh = _mm_loadu_pd(pr->act_vmax), vl = _mm_loadu_pd(pr->act_vmin);
        m = _mm_or_pd(m, _mm_cmpgt_pd(V, vh));
        V = _mm_min_pd(V, vh);
        m = _mm_or_pd(m, _mm_cmplt_pd(V, vl));
        V = _mm_max_pd(V, vl);
        clip = _mm_movemask_pd(m);
    }
    _mm_storeu_pd(q_out, q);
    _mm_storeu_pd(d, _mm_sub_pd(V, bias));
    return clip;
}
#endif

/* The actuators of both axes (DAC, amplifier, hysteresis, creep) for DAC inputs u[2]: sets
 * st->priv.w (the drives [u volts]), q_out[2] (DAC values) and sat[2]. Creep in scaled form, zeta_i = a_i z_i:
 *     w = e + ((sum_i beta_i zeta_i) + G e),  G = sum_i gamma_i   (the sum as in ns_stage_creep_scalar)
 *     zeta_i <- beta_i zeta_i + gamma_i e,  beta_i = 1 - alpha_i, gamma_i = a_i alpha_i
 * (w = e + sum_i zeta_i(new), arranged so that e enters w through one multiply-add)
 * with the axes' terms interleaved (the shorter axis, and an odd count, padded with beta = 1,
 * gamma = 0: such a term stays exactly 0). */
NS_SIMD_INLINE void ns_stage_actuator2(ns_stage *st, const double *u, double *q_out, int *sat) {
    const ns_stage_cfg *c = st->cfg;
    const unsigned fl = st->flags;
    double d[2], e[2];
    int clip, a;
    clip = NS_SIMD_PICK2(ns_stage_dac)(&st->priv, fl, u, q_out, d);
    sat[0] = clip & 1;
    sat[1] = (clip >> 1) & 1;
    if (fl & NS_FX_HYSTERESIS) {
#if defined(__GNUC__) && __GNUC__ >= 8
#pragma GCC unroll 2
#endif
        for (a = 0; a < 2; ++a) {
            if (c->axis[a].n_play == 0) continue;
            d[a] = st->priv.hyst_lazy[a] ? ns_stage_play_lazy(st, a, d[a]) : ns_stage_play_plain(st, a, d[a]);
        }
    }
    e[0] = d[0] * st->priv.inv_gain[0];
    e[1] = d[1] * st->priv.inv_gain[1];
    if ((fl & NS_FX_CREEP) && st->priv.n_creep2 > 0) {
        double cs[2];
        NS_SIMD_PICK(ns_stage_creep)(st->priv.creep_c, st->priv.n_creep2, st->priv.creep_z, e, cs);
        st->priv.w[0] = e[0] + (cs[0] + st->priv.creep_gsum[0] * e[0]);
        st->priv.w[1] = e[1] + (cs[1] + st->priv.creep_gsum[1] * e[1]);
    } else {
        st->priv.w[0] = e[0];
        st->priv.w[1] = e[1];
    }
}

/* One 2x2 block: its 8 coefficient pairs at pk + q s (q = 0..7), state x[0..1]:
 *   v += P_4 x_0 + P_5 x_1  (v_x, v_y),  p += P_6 x_0 + P_7 x_1  (p_x, p_y)   (C Phi x)
 *   y = (P_0 x_0 + P_1 x_1) + (P_2 w_x + P_3 w_y),  x <- y. */
static inline void ns_stage_2x2_one_scalar(const double *pk, int s, double *x, double w0, double w1, double *v,
                                           double *p) {
    const double x0 = x[0], x1 = x[1];
    const double y0 = (pk[0] * x0 + pk[s] * x1) + (pk[2 * s] * w0 + pk[3 * s] * w1);
    const double y1 = (pk[1] * x0 + pk[s + 1] * x1) + (pk[2 * s + 1] * w0 + pk[3 * s + 1] * w1);
    v[0] += pk[4 * s] * x0 + pk[5 * s] * x1;
    v[1] += pk[4 * s + 1] * x0 + pk[5 * s + 1] * x1;
    p[0] += pk[6 * s] * x0 + pk[7 * s] * x1;
    p[1] += pk[6 * s + 1] * x0 + pk[7 * s + 1] * x1;
    x[0] = y0;
    x[1] = y1;
}

/* The n2 2x2 blocks (packed as in ns_stage.c): acc = (v_x, v_y, p_x, p_y) summed as
 * (even blocks + odd blocks) + the last block when n2 is odd. */
static inline void ns_stage_2x2_scalar(const double *pk, int n2, double *x, double w0, double w1, double *acc) {
    double ve[2] = {0, 0}, pe[2] = {0, 0}, vo[2] = {0, 0}, po[2] = {0, 0}, v[2], p[2];
    int b;
    for (b = 0; b + 1 < n2; b += 2, pk += 32, x += 4) {
        ns_stage_2x2_one_scalar(pk, 4, x, w0, w1, ve, pe);
        ns_stage_2x2_one_scalar(pk + 2, 4, x + 2, w0, w1, vo, po);
    }
    v[0] = ve[0] + vo[0]; v[1] = ve[1] + vo[1];
    p[0] = pe[0] + po[0]; p[1] = pe[1] + po[1];
    if (b < n2) ns_stage_2x2_one_scalar(pk, 2, x, w0, w1, v, p);
    acc[0] = v[0]; acc[1] = v[1]; acc[2] = p[0]; acc[3] = p[1];
}

#if NS_SIMD_SSE2
/* ns_stage_2x2_one_scalar with both rows (and v_x, v_y; p_x, p_y) in the lanes of a register. */
static inline void ns_stage_2x2_one_sse2(const double *pk, int s, double *x, __m128d w0b, __m128d w1b, __m128d *v,
                                         __m128d *p) {
    const __m128d xv = _mm_loadu_pd(x);
    const __m128d x0 = _mm_unpacklo_pd(xv, xv), x1 = _mm_unpackhi_pd(xv, xv);
    const __m128d gw = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk + 2 * s), w0b), _mm_mul_pd(_mm_loadu_pd(pk + 3 * s), w1b));
    const __m128d y = _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk), x0), _mm_mul_pd(_mm_loadu_pd(pk + s), x1)), gw);
    *v = _mm_add_pd(*v, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk + 4 * s), x0), _mm_mul_pd(_mm_loadu_pd(pk + 5 * s), x1)));
    *p = _mm_add_pd(*p, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(pk + 6 * s), x0), _mm_mul_pd(_mm_loadu_pd(pk + 7 * s), x1)));
    _mm_storeu_pd(x, y);
}

static inline void ns_stage_2x2_sse2(const double *pk, int n2, double *x, double w0, double w1, double *acc) {
    const __m128d w0b = _mm_set1_pd(w0), w1b = _mm_set1_pd(w1);
    __m128d ve = _mm_setzero_pd(), pe = _mm_setzero_pd(), vo = _mm_setzero_pd(), po = _mm_setzero_pd(), v, p;
    int b;
    for (b = 0; b + 1 < n2; b += 2, pk += 32, x += 4) {
        ns_stage_2x2_one_sse2(pk, 4, x, w0b, w1b, &ve, &pe);
        ns_stage_2x2_one_sse2(pk + 2, 4, x + 2, w0b, w1b, &vo, &po);
    }
    v = _mm_add_pd(ve, vo);
    p = _mm_add_pd(pe, po);
    if (b < n2) ns_stage_2x2_one_sse2(pk, 2, x, w0b, w1b, &v, &p);
    _mm_storeu_pd(acc, v);
    _mm_storeu_pd(acc + 2, p);
}
#endif

#if NS_SIMD_AVX
/* Two blocks at once (block 2m in lanes 0-1, block 2m + 1 in lanes 2-3). */
static inline void ns_stage_2x2_avx(const double *restrict pk, int n2, double *restrict x, double w0, double w1,
                                    double *acc) {
    const __m256d w0b = _mm256_set1_pd(w0), w1b = _mm256_set1_pd(w1);
    __m256d av = _mm256_setzero_pd(), ap = _mm256_setzero_pd();
    __m128d v, p;
    int b;
    for (b = 0; b + 1 < n2; b += 2, pk += 32, x += 4) {
        const __m256d xv = _mm256_loadu_pd(x);
        const __m256d x0 = _mm256_unpacklo_pd(xv, xv), x1 = _mm256_unpackhi_pd(xv, xv);
        const __m256d gw = _mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(pk + 8), w0b), _mm256_mul_pd(_mm256_loadu_pd(pk + 12), w1b));
        const __m256d y = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(pk), x0),
                                                      _mm256_mul_pd(_mm256_loadu_pd(pk + 4), x1)), gw);
        av = _mm256_add_pd(av, _mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(pk + 16), x0), _mm256_mul_pd(_mm256_loadu_pd(pk + 20), x1)));
        ap = _mm256_add_pd(ap, _mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(pk + 24), x0), _mm256_mul_pd(_mm256_loadu_pd(pk + 28), x1)));
        _mm256_storeu_pd(x, y);
    }
    v = _mm_add_pd(_mm256_castpd256_pd128(av), _mm256_extractf128_pd(av, 1));   /* even + odd blocks */
    p = _mm_add_pd(_mm256_castpd256_pd128(ap), _mm256_extractf128_pd(ap, 1));
    if (b < n2) ns_stage_2x2_one_sse2(pk, 2, x, _mm_set1_pd(w0), _mm_set1_pd(w1), &v, &p);
    _mm_storeu_pd(acc, v);
    _mm_storeu_pd(acc + 2, p);
}
#endif

/* One substep x <- Phi x + Gamma w fused with out = [c_v; c_p] x + [d_v; d_p] w at its end.
 * 1x1 and 2x2 blocks stream through the repacked coefficients (pack_blocks in ns_stage.c);
 * larger blocks (fallbacks) use the cfg arrays. Sums: out = ((1x1 part) + (2x2 part) +
 * (larger blocks)) + feed-through, each part accumulated block by block (the 2x2 part as
 * in ns_stage_2x2_scalar). */
NS_SIMD_INLINE void ns_stage_substep(ns_stage *st) {
    const ns_stage_cfg *c = st->cfg;
    const int n = c->n_states, nb = c->n_blocks, n1 = st->priv.n1, n2 = st->priv.n2, n1s = st->priv.n1s, n2k = st->priv.n2k;
    const double *restrict pk = st->priv.pack;
    const double w0 = st->priv.w[0], w1 = st->priv.w[1];
    double *restrict x = st->priv.x;
    double a0 = 0, a1 = 0, a2 = 0, a3 = 0;      /* 1x1 part: v_x, v_y, p_x, p_y */
    double b0, b1, b2, b3;                      /* 2x2 part */
    int b, off;
    for (b = 0; b < n1s; ++b, pk += 7) {
        const double xb = x[b];
        x[b] = pk[0] * xb + (pk[1] * w0 + pk[2] * w1);
        a0 += pk[3] * xb;
        a1 += pk[4] * xb;
        a2 += pk[5] * xb;
        a3 += pk[6] * xb;
    }
    {
        double acc[4];
        NS_SIMD_PICK(ns_stage_2x2)(pk, n2k, x + n1s, w0, w1, acc);
        b0 = acc[0]; b1 = acc[1]; b2 = acc[2]; b3 = acc[3];
        off = n1 + 2 * n2;
    }
    a0 += b0; a1 += b1; a2 += b2; a3 += b3;
    if (n1 + n2 < nb) {
        const double *restrict phi = c->phi + n1 + 4 * n2;
        const double *restrict g = c->gamma + 2 * off;
        double *restrict xn = st->priv.xn;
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
    st->priv.out[0] = a0 + (st->priv.hw_v[0] * w0 + st->priv.hw_v[2] * w1);
    st->priv.out[1] = a1 + (st->priv.hw_v[1] * w0 + st->priv.hw_v[3] * w1);
    st->priv.out[2] = a2 + (st->priv.hw_p[0] * w0 + st->priv.hw_p[2] * w1);
    st->priv.out[3] = a3 + (st->priv.hw_p[1] * w0 + st->priv.hw_p[3] * w1);
}

/* ns_stage_step without checks (u finite): q[2] DAC values, sat[2] clip flags. */
NS_SIMD_INLINE void ns_stage_step_fast(ns_stage *st, const double *u, double *q, int *sat) {
    const int M = st->cfg->oversample;
    int j;
    ns_stage_actuator2(st, u, q, sat);
    ns_stage_substep(st);
    for (j = 1; j < M; ++j) {              /* intermediate substeps go into the delay line */
        ns_stage_ring_push(st, st->priv.out[0], st->priv.out[1]);
        ns_stage_substep(st);
    }
    st->k++;
    st->priv.sampled = 0;
}

/* ---- the closed loop ---- */
/* Internal: the loop of ns_sim_run (equations in ns_sim.h), compiled twice: in ns_sim.c
 * (SSE2, or scalar) and in ns_avx.c (AVX); the build of each picks the kernels (ns_simd.h),
 * with the same operations in the same order, so the same bits. */

#include <math.h>
#include "nanoscan/ns_sim.h"
#include "ns_modal_impl.h"
#include "ns_ss_impl.h"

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

/* Internal: inlined step of ns_modal (difference equation in ns_modal.h). */
#ifndef NANOSCAN_NS_MODAL_IMPL_H
#define NANOSCAN_NS_MODAL_IMPL_H

#include "ns_simd.h"       /* first: compiler settings, SIMD builds */
#include "nanoscan/ns_modal.h"

static inline double ns_modal_step_fast(ns_modal *m, double e) {
    const double *restrict p = m->coef;
    double *restrict x = m->x;
    const int n1 = m->n1, n2 = m->n2;
    double ye = 0.0, yo = 0.0, y0, y1 = 0.0;
    int i;
    for (i = 0; i + 1 < n1; i += 2, p += 6) {  /* 1x1 blocks in twos: even and odd sums */
        const double xa = x[i], xb = x[i + 1];
        ye += p[2] * xa;
        yo += p[5] * xb;
        x[i] = p[0] * xa + p[1] * e;
        x[i + 1] = p[3] * xb + p[4] * e;
    }
    y0 = ye + yo;
    if (i < n1) {                               /* an odd last one */
        const double xi = x[i];
        y0 += p[2] * xi;
        x[i] = p[0] * xi + p[1] * e;
        p += 3;
    }
    if (n2) {                                   /* (no arithmetic on x = NULL when n1 + n2 = 0) */
        x += n1;
        for (i = 0; i < n2; ++i, p += 8, x += 2) {
            const double x0 = x[0], x1 = x[1];
            y1 += p[6] * x0 + p[7] * x1;
            x[0] = (p[0] * x0 + p[1] * x1) + p[4] * e;
            x[1] = (p[2] * x0 + p[3] * x1) + p[5] * e;
        }
    }
    return (y0 + y1) + m->d * e;                /* e enters last: one multiply-add of latency */
}

/* Two SISO controllers of the same shape (n1, n2) stepped together, x in lane 0 and y in
 * lane 1 of SSE2 pairs (ns_sim_run). pack (6 n1 + 16 n2 doubles): the 1x1 blocks in twos,
 * (phi, b, c) each as (x_i, y_i, x_i+1, y_i+1), an odd last one as (x, y) pairs of (phi, b, c);
 * per 2x2 block (p00, p01, p10, p11, b0, b1, c0, c1), each as an (x, y) pair; x2: the two
 * states interleaved. Each lane does the operations of ns_modal_step_fast in its order (the
 * 1x1 outputs summed as (even blocks + odd blocks) + an odd last block), so the outputs are
 * bit-identical to two ns_modal_step calls: ns_modal_pair_step_scalar, and its versions
 * _sse2 (x, y in the lanes of one register) and _avx (two 1x1 blocks of both axes at once). */
#define NS_MODAL_PAIR_MAX 1024                     /* doubles of pack (and of x2) */

static inline int ns_modal_pair_ok(const ns_modal *mx, const ns_modal *my) {
    return mx->n1 == my->n1 && mx->n2 == my->n2 && 6 * mx->n1 + 16 * mx->n2 <= NS_MODAL_PAIR_MAX;
}

static inline void ns_modal_pair_pack(const ns_modal *mx, const ns_modal *my, double *pack, double *x2) {
    const int n1 = mx->n1, n = 3 * mx->n1 + 8 * mx->n2, ns = mx->n1 + 2 * mx->n2;
    int i, j, q;
    /* 1x1 blocks in twos (i, i + 1): (phi, b, c) each as (x_i, y_i, x_i+1, y_i+1); an odd last
     * block as (phi, b, c) pairs; then the 2x2 blocks, each coefficient as an (x, y) pair */
    for (i = 0; i + 1 < n1; i += 2)
        for (q = 0; q < 3; ++q)
            for (j = 0; j < 2; ++j) {
                pack[6 * i + 4 * q + 2 * j] = mx->coef[3 * (i + j) + q];
                pack[6 * i + 4 * q + 2 * j + 1] = my->coef[3 * (i + j) + q];
            }
    for (i = 3 * i; i < n; ++i) { pack[2 * i] = mx->coef[i]; pack[2 * i + 1] = my->coef[i]; }
    for (i = 0; i < ns; ++i) { x2[2 * i] = mx->x[i]; x2[2 * i + 1] = my->x[i]; }
}

static inline void ns_modal_pair_unpack(ns_modal *mx, ns_modal *my, const double *x2) {
    const int ns = mx->n1 + 2 * mx->n2;
    int i;
    for (i = 0; i < ns; ++i) { mx->x[i] = x2[2 * i]; my->x[i] = x2[2 * i + 1]; }
}

static inline void ns_modal_pair_step_scalar(const double *restrict p, int n1, int n2, double dx, double dy,
                                      double *restrict x, const double *e, double *y) {
    int i;
    double yex = 0.0, yey = 0.0, yox = 0.0, yoy = 0.0, y0x, y0y, y1x = 0.0, y1y = 0.0;
    for (i = 0; i + 1 < n1; i += 2, p += 12, x += 4) {
        const double ax = x[0], ay = x[1], bx = x[2], by = x[3];
        yex += p[8] * ax; yey += p[9] * ay;
        yox += p[10] * bx; yoy += p[11] * by;
        x[0] = p[0] * ax + p[4] * e[0];
        x[1] = p[1] * ay + p[5] * e[1];
        x[2] = p[2] * bx + p[6] * e[0];
        x[3] = p[3] * by + p[7] * e[1];
    }
    y0x = yex + yox; y0y = yey + yoy;
    if (i < n1) {
        const double xx = x[0], xy = x[1];
        y0x += p[4] * xx;
        y0y += p[5] * xy;
        x[0] = p[0] * xx + p[2] * e[0];
        x[1] = p[1] * xy + p[3] * e[1];
        p += 6; x += 2;
    }
    for (i = 0; i < n2; ++i, p += 16, x += 4) {
        const double a0 = x[0], b0 = x[1], a1 = x[2], b1 = x[3];
        y1x += p[12] * a0 + p[14] * a1;
        y1y += p[13] * b0 + p[15] * b1;
        x[0] = (p[0] * a0 + p[2] * a1) + p[8] * e[0];
        x[1] = (p[1] * b0 + p[3] * b1) + p[9] * e[1];
        x[2] = (p[4] * a0 + p[6] * a1) + p[10] * e[0];
        x[3] = (p[5] * b0 + p[7] * b1) + p[11] * e[1];
    }
    y[0] = (y0x + y1x) + dx * e[0];
    y[1] = (y0y + y1y) + dy * e[1];
}

#if NS_SIMD_SSE2
/* The part of a paired step after the 1x1 pairs, shared by the SSE2 and AVX kernels: the odd 1x1
 * block left over (odd != 0), the 2x2 blocks, and the output y = y0 + y1 + D e. */
static inline void ns_modal_pair_tail_sse2(const double *restrict p, int odd, int n2, double dx, double dy,
                                           double *restrict x, __m128d ev, __m128d y0, double *y) {
    __m128d y1 = _mm_setzero_pd();
    int i;
    if (odd) {
        const __m128d xi = _mm_loadu_pd(x);
        y0 = _mm_add_pd(y0, _mm_mul_pd(_mm_loadu_pd(p + 4), xi));
        _mm_storeu_pd(x, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p), xi), _mm_mul_pd(_mm_loadu_pd(p + 2), ev)));
        p += 6; x += 2;
    }
    for (i = 0; i < n2; ++i, p += 16, x += 4) {
        const __m128d x0 = _mm_loadu_pd(x), x1 = _mm_loadu_pd(x + 2);
        y1 = _mm_add_pd(y1, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p + 12), x0), _mm_mul_pd(_mm_loadu_pd(p + 14), x1)));
        _mm_storeu_pd(x, _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p), x0), _mm_mul_pd(_mm_loadu_pd(p + 2), x1)),
                                    _mm_mul_pd(_mm_loadu_pd(p + 8), ev)));
        _mm_storeu_pd(x + 2, _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p + 4), x0), _mm_mul_pd(_mm_loadu_pd(p + 6), x1)),
                                        _mm_mul_pd(_mm_loadu_pd(p + 10), ev)));
    }
    _mm_storeu_pd(y, _mm_add_pd(_mm_add_pd(y0, y1), _mm_mul_pd(_mm_set_pd(dy, dx), ev)));
}
#endif

#if NS_SIMD_SSE2
static inline void ns_modal_pair_step_sse2(const double *restrict p, int n1, int n2, double dx, double dy,
                                      double *restrict x, const double *e, double *y) {
    int i;
    const __m128d ev = _mm_set_pd(e[1], e[0]);    /* written as scalars: no store-forwarding stall */
    __m128d ye = _mm_setzero_pd(), yo = _mm_setzero_pd(), y0;
    for (i = 0; i + 1 < n1; i += 2, p += 12, x += 4) {
        const __m128d xa = _mm_loadu_pd(x), xb = _mm_loadu_pd(x + 2);
        ye = _mm_add_pd(ye, _mm_mul_pd(_mm_loadu_pd(p + 8), xa));
        yo = _mm_add_pd(yo, _mm_mul_pd(_mm_loadu_pd(p + 10), xb));
        _mm_storeu_pd(x, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p), xa), _mm_mul_pd(_mm_loadu_pd(p + 4), ev)));
        _mm_storeu_pd(x + 2, _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p + 2), xb), _mm_mul_pd(_mm_loadu_pd(p + 6), ev)));
    }
    y0 = _mm_add_pd(ye, yo);
    ns_modal_pair_tail_sse2(p, i < n1, n2, dx, dy, x, ev, y0, y);
}
#endif

#if NS_SIMD_AVX
/* The 1x1 blocks two at a time in AVX registers, lanes (x_i, y_i, x_i+1, y_i+1): lanes 0-1 sum
 * the even blocks, lanes 2-3 the odd ones, as the SSE2 version. */
static inline void ns_modal_pair_step_avx(const double *restrict p, int n1, int n2, double dx, double dy,
                                          double *restrict x, const double *e, double *y) {
    const __m128d ev = _mm_set_pd(e[1], e[0]);    /* written as scalars: no store-forwarding stall */
    const __m256d e4 = _mm256_insertf128_pd(_mm256_castpd128_pd256(ev), ev, 1);
    __m256d y4 = _mm256_setzero_pd();
    __m128d y0;
    int i;
    for (i = 0; i + 1 < n1; i += 2, p += 12, x += 4) {
        const __m256d xv = _mm256_loadu_pd(x);
        y4 = _mm256_add_pd(y4, _mm256_mul_pd(_mm256_loadu_pd(p + 8), xv));
        _mm256_storeu_pd(x, _mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(p), xv), _mm256_mul_pd(_mm256_loadu_pd(p + 4), e4)));
    }
    y0 = _mm_add_pd(_mm256_castpd256_pd128(y4), _mm256_extractf128_pd(y4, 1));
    ns_modal_pair_tail_sse2(p, i < n1, n2, dx, dy, x, ev, y0, y);
}
#endif

#endif

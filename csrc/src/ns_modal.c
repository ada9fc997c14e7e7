/* GCC's -O3 vectorizers pack the short fixed-shape recursions of the step paths into
 * shuffles and spills that cost more than they save (yong2009 stage, measured: 56 -> 37 ns
 * per sample without them); the step paths are therefore compiled without them. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-tree-vectorize")
#endif
#include <stddef.h>
#include "nanoscan/ns_modal.h"
#include "ns_modal_impl.h"

ns_status ns_modal_init(ns_modal *m, int n1, int n2, const double *coef, double d, double *x) {
    if (!m || n1 < 0 || n2 < 0) return NS_ERR_ARG;
    if ((n1 + n2) > 0 && (!coef || !x)) return NS_ERR_ARG;
    m->n1 = n1; m->n2 = n2; m->coef = coef; m->d = d; m->x = x;
    return ns_modal_reset(m);
}

ns_status ns_modal_reset(ns_modal *m) {
    int i;
    if (!m) return NS_ERR_ARG;
    for (i = 0; i < m->n1 + 2 * m->n2; ++i) m->x[i] = 0.0;
    return NS_OK;
}

double ns_modal_step(ns_modal *m, double e) { return ns_modal_step_fast(m, e); }

#if NS_MODAL_HAVE_AVX
#include <immintrin.h>
/* ns_modal_pair_step with the 1x1 blocks two at a time in AVX registers, lanes (x_i, y_i,
 * x_i+1, y_i+1): lanes 0-1 sum the even blocks, lanes 2-3 the odd ones, as the SSE2 path. */
__attribute__((target("avx"))) void ns_modal_pair_step_avx(const double *restrict p, int n1, int n2, double dx,
                                                           double dy, double *restrict x, const double *e, double *y) {
    const __m128d ev = _mm_set_pd(e[1], e[0]);    /* written as scalars: no store-forwarding stall */
    const __m256d e4 = _mm256_insertf128_pd(_mm256_castpd128_pd256(ev), ev, 1);
    __m256d y4 = _mm256_setzero_pd();
    __m128d y0, y1 = _mm_setzero_pd();
    int i;
    for (i = 0; i + 1 < n1; i += 2, p += 12, x += 4) {
        const __m256d xv = _mm256_loadu_pd(x);
        y4 = _mm256_add_pd(y4, _mm256_mul_pd(_mm256_loadu_pd(p + 8), xv));
        _mm256_storeu_pd(x, _mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(p), xv), _mm256_mul_pd(_mm256_loadu_pd(p + 4), e4)));
    }
    y0 = _mm_add_pd(_mm256_castpd256_pd128(y4), _mm256_extractf128_pd(y4, 1));
    if (i < n1) {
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

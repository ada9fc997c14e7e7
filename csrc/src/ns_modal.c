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
__attribute__((target("avx"))) void ns_modal_pair_step_avx(const double *restrict p, int n1, int n2, double dx,
                                                           double dy, double *restrict x, const double *e, double *y) {
    ns_modal_pair_step_avx_inl(p, n1, n2, dx, dy, x, e, y);
}
#endif

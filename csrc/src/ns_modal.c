#include "ns_simd.h"       /* first: compiler settings, SIMD builds */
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

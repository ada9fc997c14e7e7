/* Internal: inlined step of ns_modal (difference equation in ns_modal.h). */
#ifndef NANOSCAN_NS_MODAL_IMPL_H
#define NANOSCAN_NS_MODAL_IMPL_H

#include "nanoscan/ns_modal.h"

static inline double ns_modal_step_fast(ns_modal *m, double e) {
    const double *restrict p = m->coef;
    double *restrict x = m->x;
    const int n1 = m->n1, n2 = m->n2;
    double y0 = m->d * e, y1 = 0.0;
    int i;
    for (i = 0; i < n1; ++i, p += 3) {
        const double xi = x[i];
        y0 += p[2] * xi;
        x[i] = p[0] * xi + p[1] * e;
    }
    x += n1;
    for (i = 0; i < n2; ++i, p += 8, x += 2) {
        const double x0 = x[0], x1 = x[1];
        y1 += p[6] * x0 + p[7] * x1;
        x[0] = (p[0] * x0 + p[1] * x1) + p[4] * e;
        x[1] = (p[2] * x0 + p[3] * x1) + p[5] * e;
    }
    return y0 + y1;
}

#endif

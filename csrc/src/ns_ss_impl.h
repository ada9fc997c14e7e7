/* Internal: the inlined step of ns_ss (see ns_ss.h for the difference equation). */
#ifndef NANOSCAN_NS_SS_IMPL_H
#define NANOSCAN_NS_SS_IMPL_H

#include "nanoscan/ns_ss.h"

/* y = C x + D u, then x <- A x + B u. The new state is written into the scratch vector and
 * the two buffers swap roles (ss->x always points at the current state). */
static inline void ns_ss_step_fast(ns_ss *ss, const double *u, double *y) {
    const int nx = ss->nx, nu = ss->nu, ny = ss->ny;
    const double *restrict A = ss->A, *restrict B = ss->B, *restrict C = ss->C, *restrict D = ss->D;
    const double *restrict x = ss->x;
    double *restrict xn = ss->work;
    int i, j;
    for (i = 0; i < ny; ++i) {
        /* no pointer arithmetic on C when nx = 0: a static gain may have C = NULL (ns_ss.h) */
        const double *restrict c = nx ? C + (size_t)i * nx : C, *restrict d = D + (size_t)i * nu;
        double acc0 = 0.0, acc1 = 0.0;
        for (j = 0; j < nu; ++j) acc1 += d[j] * u[j];
        for (j = 0; j + 1 < nx; j += 2) {   /* two independent add chains */
            acc0 += c[j] * x[j];
            acc1 += c[j + 1] * x[j + 1];
        }
        if (j < nx) acc0 += c[j] * x[j];
        y[i] = acc0 + acc1;
    }
    if (nx == 0) return;
    for (i = 0; i < nx; ++i) {
        const double *restrict a = A + (size_t)i * nx, *restrict b = B + (size_t)i * nu;
        const int j0 = (ss->hess && i > 0) ? i - 1 : 0;
        double acc0 = 0.0, acc1 = 0.0, acc2 = 0.0, acc3 = 0.0;
        for (j = 0; j < nu; ++j) acc3 += b[j] * u[j];
        for (j = j0; j + 3 < nx; j += 4) {  /* four independent add chains */
            acc0 += a[j] * x[j];
            acc1 += a[j + 1] * x[j + 1];
            acc2 += a[j + 2] * x[j + 2];
            acc3 += a[j + 3] * x[j + 3];
        }
        for (; j < nx; ++j) acc0 += a[j] * x[j];
        xn[i] = (acc0 + acc1) + (acc2 + acc3);
    }
    ss->work = ss->x;
    ss->x = xn;
}

#endif

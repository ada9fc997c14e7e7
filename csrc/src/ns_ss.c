#include <string.h>
#include "nanoscan/ns_ss.h"

ns_status ns_ss_init(ns_ss *ss, int nx, int nu, int ny, const double *A, const double *B,
                     const double *C, const double *D, double *x, double *work) {
    if (!ss || nx < 0 || nu < 1 || nu > NS_SS_MAX_IO || ny < 1 || ny > NS_SS_MAX_IO || !D)
        return NS_ERR_ARG;
    if (nx > 0 && (!A || !B || !C || !x || !work)) return NS_ERR_ARG;
    ss->nx = nx; ss->nu = nu; ss->ny = ny;
    ss->A = A; ss->B = B; ss->C = C; ss->D = D;
    ss->x = x; ss->work = work;
    return ns_ss_reset(ss);
}

ns_status ns_ss_reset(ns_ss *ss) {
    if (!ss) return NS_ERR_ARG;
    if (ss->nx > 0) memset(ss->x, 0, (size_t)ss->nx * sizeof(double));
    return NS_OK;
}

void ns_ss_step(ns_ss *ss, const double *u, double *y) {
    const int nx = ss->nx, nu = ss->nu, ny = ss->ny;
    const double *A = ss->A, *B = ss->B, *C = ss->C, *D = ss->D;
    double *x = ss->x, *xn = ss->work;
    int i, j;
    for (i = 0; i < ny; ++i) {
        double acc = 0.0;
        const double *c = C + (size_t)i * nx, *d = D + (size_t)i * nu;
        for (j = 0; j < nx; ++j) acc += c[j] * x[j];
        for (j = 0; j < nu; ++j) acc += d[j] * u[j];
        y[i] = acc;
    }
    if (nx == 0) return;
    for (i = 0; i < nx; ++i) {
        double acc = 0.0;
        const double *a = A + (size_t)i * nx, *b = B + (size_t)i * nu;
        for (j = 0; j < nx; ++j) acc += a[j] * x[j];
        for (j = 0; j < nu; ++j) acc += b[j] * u[j];
        xn[i] = acc;
    }
    memcpy(x, xn, (size_t)nx * sizeof(double));
}
